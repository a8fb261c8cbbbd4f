//! The training loop: L_gp + L_gd, SGD with momentum and weight decay on a warm-up + step learning
//! rate schedule, gradient-norm clipping, periodic checkpoints that a run resumes from, a JSON-lines
//! log, and a clean stop (keeping the last good checkpoint) when the loss or gradients stop being
//! finite.
//!
//! Each scene is trained with several sketch queries that share one trunk pass. For a query, the
//! sketched object's grasps are the foreground. With `--other-negatives` the other objects' grasp
//! boxes also join its ROI batch as background (`roi_other_negatives`), to teach the head to
//! reject a good grasp on the wrong object, the commonest miss.

mod aux_seg;
mod checkpoint;
mod loss;
mod sgd;

pub use aux_seg::{balanced_cell_weights, AuxSeg};
pub use checkpoint::{
    export_model, init_from, kept_checkpoint_dir, load_checkpoint, load_model, RunDir,
    CHECKPOINT_FILE, LOG_FILE, STATE_FILE,
};
pub use loss::{proposals, scene_loss, scene_loss_with, smooth_l1_sum};
pub use sgd::Sgd;

use crate::data::{Augment, DataSource, Sample};
use crate::error::{io_err, Result, TrainError};
use crate::graph::SketchGraph;
use crate::net::Network;
use checkpoint::{load_aux, params_finite, save_checkpoint};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// Hyper-parameters of a run (written beside its checkpoints).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub iterations: u64,
    pub seed: u64,
    pub lr: f64,
    pub momentum: f64,
    pub weight_decay: f64,
    pub warmup: u64,
    /// The learning rate is multiplied by `lr_gamma` every `lr_step` iterations.
    pub lr_step: u64,
    pub lr_gamma: f64,
    pub clip_grad_norm: f64,
    pub rpn_batch: usize,
    pub rpn_pos_fraction: f32,
    pub rpn_pos_iou: f32,
    pub rpn_neg_iou: f32,
    pub roi_batch: usize,
    pub roi_fg_fraction: f32,
    pub roi_fg_iou: f32,
    pub train_pre_nms: usize,
    pub train_post_nms: usize,
    /// Sketch queries trained per scene (they share one trunk pass).
    pub queries_per_image: usize,
    /// Sketches in the GCN's BatchNorm batch: the step's queries plus recent ones.
    pub sketch_bn_batch: usize,
    pub checkpoint_every: u64,
    pub augment: Augment,
    /// Steps of sketch-encoder pretraining (category classification of train sketches) before
    /// the detection loss; 0 trains end to end from the start.
    #[serde(default)]
    pub sketch_pretrain_steps: u64,
    /// Additive cosine margin of the sketch pretraining's classifier (CosFace): with `m > 0` the
    /// logits are `SCALE · cos(Fs, w_k)`, less `SCALE · m` at the true category, which pushes the
    /// categories apart in angle; 0 is the plain linear classifier.
    #[serde(default)]
    pub sketch_pretrain_margin: f32,
    /// Add the other objects' ground-truth grasp boxes to each query's ROI batch as background
    /// (hard negatives for the sketch grounding).
    #[serde(default)]
    pub roi_other_negatives: bool,
    /// Weight of the auxiliary per-cell category segmentation loss on Fc ([`AuxSeg`]); 0 is off.
    #[serde(default)]
    pub aux_seg_weight: f32,
    /// Steps of trunk pretraining (category classification of object crops, [`pretrain_trunk`])
    /// before the detection loss; 0 is off.
    #[serde(default)]
    pub trunk_pretrain_steps: u64,
    /// Also export each checkpoint's model into `OUT/iter-NNNNNN/` ([`kept_checkpoint_dir`]), for
    /// selection on a validation set or `sketchgrasp average`.
    #[serde(default)]
    pub keep_checkpoints: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 10_000,
            seed: 0,
            lr: 0.01,
            momentum: 0.9,
            weight_decay: 5e-4,
            warmup: 500,
            lr_step: 2000,
            lr_gamma: 0.75,
            clip_grad_norm: 10.0,
            rpn_batch: 256,
            rpn_pos_fraction: 0.5,
            rpn_pos_iou: 0.7,
            rpn_neg_iou: 0.3,
            roi_batch: 512,
            roi_fg_fraction: 0.25,
            roi_fg_iou: 0.5,
            train_pre_nms: 1000,
            train_post_nms: 500,
            queries_per_image: 2,
            sketch_bn_batch: 8,
            checkpoint_every: 500,
            augment: Augment::default(),
            sketch_pretrain_steps: 0,
            sketch_pretrain_margin: 0.0,
            roi_other_negatives: false,
            aux_seg_weight: 0.0,
            trunk_pretrain_steps: 0,
            keep_checkpoints: false,
        }
    }
}

impl TrainConfig {
    pub fn lr_at(&self, iteration: u64) -> f64 {
        let step = self.lr * self.lr_gamma.powi((iteration / self.lr_step.max(1)) as i32);
        if iteration < self.warmup {
            let f = iteration as f64 / self.warmup as f64;
            step * (0.1 + 0.9 * f)
        } else {
            step
        }
    }
}

/// The loss parts of one step (means over its queries).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct LossParts {
    pub rpn_cls: f32,
    pub rpn_box: f32,
    pub roi_cls: f32,
    pub roi_box: f32,
    /// The auxiliary segmentation loss (unweighted; 0 when off).
    #[serde(default)]
    pub aux_seg: f32,
    pub total: f32,
}

impl LossParts {
    fn describe(&self) -> String {
        format!(
            "rpn_cls {} rpn_box {} roi_cls {} roi_box {}",
            self.rpn_cls, self.rpn_box, self.roi_cls, self.roi_box
        )
    }
}

/// What the loop reports after each step.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StepReport {
    pub iteration: u64,
    pub loss: LossParts,
    pub lr: f64,
    pub grad_norm: f32,
    pub seconds: f64,
}

fn remember(recent: &mut Vec<SketchGraph>, sample: &Sample, cfg: &TrainConfig) {
    for q in sample.queries.iter().take(cfg.queries_per_image) {
        recent.insert(0, q.graph.clone());
    }
    recent.truncate(cfg.sketch_bn_batch);
}

/// Train `net` on `source` for `cfg.iterations` iterations, resuming from `out`'s checkpoint when
/// `resume` is set. `on_step` sees every step (the CLI's progress bar). Returns the last report.
pub fn train(
    net: &Network,
    source: &mut dyn DataSource,
    cfg: &TrainConfig,
    out: &Path,
    resume: bool,
    on_step: &mut dyn FnMut(&StepReport),
) -> Result<Option<StepReport>> {
    std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    let mut sgd = Sgd::new();
    let run = RunDir {
        dir: out.to_path_buf(),
    };
    let aux = (cfg.aux_seg_weight > 0.0)
        .then(|| AuxSeg::new(net.config.trunk.out_channels(), cfg.seed, &net.device))
        .transpose()?;
    let mut start = 0;
    if resume && run.has_checkpoint() {
        start = load_checkpoint(net, &mut sgd, out)?;
        if let Some(a) = &aux {
            load_aux(a, out)?;
        }
    } else if !resume && run.has_checkpoint() {
        return Err(TrainError::Checkpoint {
            path: out.display().to_string(),
            why: "already holds a checkpoint: pass --resume to continue it, or choose a new \
                  output directory"
                .into(),
        });
    }
    let mut last_good = start;
    let log_path = out.join(LOG_FILE);
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| io_err(&log_path, e))?;
    let mut recent: Vec<SketchGraph> = Vec::new();
    // The GCN's BatchNorm batch borrows recent queries; a resumed run rebuilds them from the data
    // (deterministic per iteration) so it continues exactly as an uninterrupted one.
    let history = cfg.sketch_bn_batch.div_ceil(cfg.queries_per_image.max(1)) as u64;
    for j in start.saturating_sub(history)..start {
        remember(&mut recent, &source.sample(j)?, cfg);
    }
    // The network's parameters plus the auxiliary head's (the same variables, shared).
    let mut trained = net.params.vars.clone();
    trained.extend(aux.iter().flat_map(|a| a.vars.clone()));
    let mut last = None;
    for it in start..cfg.iterations {
        let t0 = std::time::Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ it.wrapping_mul(0x2545_F491_4F6C_DD1D));
        let mut sample = source.sample(it)?;
        cfg.augment.apply(&mut sample, &mut rng);
        let (loss, parts) = scene_loss_with(net, aux.as_ref(), &sample, &recent, cfg, &mut rng)?;
        let diverged = |loss: f32| TrainError::Diverged {
            iteration: it,
            loss,
            parts: parts.describe(),
            last_good,
            dir: out.display().to_string(),
        };
        if !parts.total.is_finite() {
            return Err(diverged(parts.total));
        }
        let grads = loss.backward()?;
        let lr = cfg.lr_at(it);
        let grad_norm = sgd.step(&trained, &grads, cfg, lr)?;
        if !grad_norm.is_finite() {
            return Err(diverged(parts.total));
        }
        remember(&mut recent, &sample, cfg);
        let report = StepReport {
            iteration: it + 1,
            loss: parts,
            lr,
            grad_norm,
            seconds: t0.elapsed().as_secs_f64(),
        };
        let line = serde_json::to_string(&report).map_err(|e| io_err(&log_path, e))?;
        writeln!(log, "{line}").map_err(|e| io_err(&log_path, e))?;
        on_step(&report);
        let done = it + 1;
        if done.is_multiple_of(cfg.checkpoint_every) || done == cfg.iterations {
            if !params_finite(net)? {
                return Err(diverged(f32::NAN));
            }
            save_checkpoint(net, aux.as_ref(), &sgd, cfg, out, done)?;
            if cfg.keep_checkpoints {
                export_model(net, &kept_checkpoint_dir(out, done))?;
            }
            last_good = done;
        }
        last = Some(report);
    }
    Ok(last)
}
