//! The training loop: L_gp + L_gd, SGD with momentum and weight decay on a warm-up + step learning
//! rate schedule, gradient-norm clipping, periodic checkpoints that a run resumes from, a JSON-lines
//! log, and a clean stop (keeping the last good checkpoint) when the loss or gradients stop being
//! finite.
//!
//! Each scene is trained with several sketch queries that share one trunk pass. For a query, the
//! sketched object's grasps are the foreground. With `--other-negatives` the other objects' grasp
//! boxes also join its ROI batch as background (`roi_other_negatives`), to teach the head to
//! reject a good grasp on the wrong object, the commonest miss.

use crate::boxes::{self, BoxF};
use crate::data::{grasp_box, Augment, DataSource, Sample};
use crate::error::{io_err, Result, TrainError};
use crate::graph::SketchGraph;
use crate::net::Network;
use crate::targets::{roi_targets, rpn_targets};
use candle_core::{DType, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sketchgrasp_model::config::ModelConfig;
use sketchgrasp_model::grasp::angle_to_class;
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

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

/// Smooth L1 with transition `beta`, summed: 0.5·min(d, β)²/β + (d − min(d, β)).
pub fn smooth_l1_sum(pred: &Tensor, target: &Tensor, beta: f64) -> Result<Tensor> {
    let d = (pred - target)?.abs()?;
    let m = d.clamp(0.0, beta)?;
    let quad = (m.sqr()? * (0.5 / beta))?;
    Ok((quad + (d - m)?)?.sum_all()?)
}

/// RPN proposals from one query's logits and deltas: top `pre` by score, decoded, clipped, small
/// boxes dropped, NMS, at most `post`. Returns boxes and scores (logits).
#[allow(clippy::too_many_arguments)]
pub fn proposals(
    net: &Network,
    logits: &[f32],
    deltas: &[f32],
    anchors: &[BoxF],
    width: usize,
    height: usize,
    pre: usize,
    post: usize,
) -> (Vec<BoxF>, Vec<f32>) {
    let rpn = &net.config.rpn;
    let order = boxes::argsort_desc(logits);
    let mut cand = Vec::new();
    let mut scores = Vec::new();
    for &i in order.iter().take(pre) {
        let b = boxes::decode(&anchors[i], &deltas[4 * i..4 * i + 4], &rpn.box_weights);
        let b = boxes::clip(&b, width as f32, height as f32);
        if b[2] - b[0] >= rpn.min_size && b[3] - b[1] >= rpn.min_size {
            cand.push(b);
            scores.push(logits[i]);
        }
    }
    let idx: Vec<usize> = (0..cand.len()).collect();
    let keep = boxes::nms(&cand, &idx, rpn.nms_threshold, post);
    (
        keep.iter().map(|&k| cand[k]).collect(),
        keep.iter().map(|&k| scores[k]).collect(),
    )
}

/// An auxiliary head for training only (never exported): per Fc cell, the category of the object
/// seen at the cell's centre pixel, or background. It makes the trunk tell categories apart in
/// the image, the half of sketch grounding the detection losses teach slowly from scratch.
pub struct AuxSeg {
    pub vars: BTreeMap<String, Var>,
}

impl AuxSeg {
    pub const CLASSES: usize = 1 + sketchgrasp_world::Category::ALL.len();

    pub fn new(channels: usize, seed: u64, dev: &candle_core::Device) -> Result<Self> {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xA5E6);
        let std = (1.0 / channels as f64).sqrt() as f32;
        let w: Vec<f32> = (0..Self::CLASSES * channels)
            .map(|_| std * (2.0 * rng.random::<f32>() - 1.0))
            .collect();
        let mut vars = BTreeMap::new();
        vars.insert(
            "aux_seg.weight".to_string(),
            Var::from_tensor(&Tensor::from_vec(w, (Self::CLASSES, channels), dev)?)?,
        );
        vars.insert(
            "aux_seg.bias".to_string(),
            Var::from_tensor(&Tensor::zeros(Self::CLASSES, DType::F32, dev)?)?,
        );
        Ok(Self { vars })
    }

    /// Cross-entropy over the cells of `fc` (1 × C × fh × fw); `None` without labels.
    fn loss(&self, fc: &Tensor, sample: &Sample, stride: usize) -> Result<Option<Tensor>> {
        if sample.labels.len() != sample.width * sample.height {
            return Ok(None);
        }
        let (_, c, fh, fw) = fc.dims4()?;
        let mut targets = Vec::with_capacity(fh * fw);
        for iy in 0..fh {
            for ix in 0..fw {
                let y = (iy * stride + stride / 2).min(sample.height - 1);
                let x = (ix * stride + stride / 2).min(sample.width - 1);
                targets.push(sample.labels[y * sample.width + x] as u32);
            }
        }
        let cells = fc.reshape((c, fh * fw))?.t()?;
        let w = self.vars["aux_seg.weight"].as_tensor();
        let b = self.vars["aux_seg.bias"].as_tensor();
        let logits = cells.matmul(&w.t()?)?.broadcast_add(b)?;
        let cell_weights = Tensor::from_vec(balanced_cell_weights(&targets), fh * fw, fc.device())?;
        let targets = Tensor::from_vec(targets, fh * fw, fc.device())?;
        // Per-cell cross-entropy, −log softmax at the target.
        let nll = candle_nn::ops::log_softmax(&logits, 1)?
            .gather(&targets.unsqueeze(1)?, 1)?
            .squeeze(1)?
            .neg()?;
        Ok(Some((nll * cell_weights)?.sum_all()?))
    }
}

/// Weights of the auxiliary loss's cells: object cells and table cells each get half the weight
/// (all of it when one kind is missing), spread evenly within the kind. Objects cover a few per
/// cent of a scene, so a plain mean would teach mostly "table or not", not which category.
pub fn balanced_cell_weights(targets: &[u32]) -> Vec<f32> {
    let objects = targets.iter().filter(|&&t| t != 0).count();
    let table = targets.len() - objects;
    let share = if objects == 0 || table == 0 { 1.0 } else { 0.5 };
    targets
        .iter()
        .map(|&t| share / if t == 0 { table } else { objects } as f32)
        .collect()
}

/// The loss of one scene: trunk once, then per query fusion, RPN, ROI head.
pub fn scene_loss(
    net: &Network,
    sample: &Sample,
    bn_extra: &[SketchGraph],
    cfg: &TrainConfig,
    rng: &mut ChaCha8Rng,
) -> Result<(Tensor, LossParts)> {
    scene_loss_with(net, None, sample, bn_extra, cfg, rng)
}

/// [`scene_loss`] plus, with `aux`, `cfg.aux_seg_weight` × the auxiliary segmentation loss.
pub fn scene_loss_with(
    net: &Network,
    aux: Option<&AuxSeg>,
    sample: &Sample,
    bn_extra: &[SketchGraph],
    cfg: &TrainConfig,
    rng: &mut ChaCha8Rng,
) -> Result<(Tensor, LossParts)> {
    sample.validate()?;
    let dev = &net.device;
    let img = net.image_tensor(&sample.rgb, sample.height, sample.width)?;
    let fc = net.trunk(&img, true)?;
    let (_, _, fh, fw) = fc.dims4()?;
    let queries: Vec<_> = sample.queries.iter().take(cfg.queries_per_image).collect();
    let mut graphs: Vec<&SketchGraph> = queries.iter().map(|q| &q.graph).collect();
    graphs.extend(
        bn_extra
            .iter()
            .take(cfg.sketch_bn_batch.saturating_sub(graphs.len())),
    );
    let fs = net.sketch(&graphs, true)?;
    let anchors = boxes::anchors(&net.config.rpn, net.config.trunk.stride(), fh, fw);
    let rcfg = &net.config.roi_head;
    let mut total: Option<Tensor> = None;
    let mut parts = LossParts::default();
    for (qi, q) in queries.iter().enumerate() {
        let f = net.fuse(&fc, &fs.get(qi)?)?;
        let rpn = net.rpn(&f)?;
        let gts: Vec<BoxF> = q.grasps.iter().map(grasp_box).collect();
        // The other objects' grasps: background for this query (all queries of the scene, also
        // those beyond `queries_per_image`).
        let others: Vec<BoxF> = if cfg.roi_other_negatives {
            sample
                .queries
                .iter()
                .filter(|o| !std::ptr::eq(*o, *q))
                .flat_map(|o| o.grasps.iter().map(grasp_box))
                .collect()
        } else {
            Vec::new()
        };
        let gt_classes: Vec<u32> = q
            .grasps
            .iter()
            .map(|g| angle_to_class(g.theta_deg) as u32)
            .collect();
        let t = rpn_targets(
            &anchors,
            &gts,
            cfg.rpn_batch,
            cfg.rpn_pos_fraction,
            cfg.rpn_pos_iou,
            cfg.rpn_neg_iou,
            &net.config.rpn.box_weights,
            rng,
        );
        let n_sampled = t.sampled.len().max(1) as f64;
        let sel = Tensor::from_vec(t.sampled.clone(), t.sampled.len(), dev)?;
        let labels = Tensor::from_vec(t.labels.clone(), t.labels.len(), dev)?;
        let l_rpn_cls = candle_nn::loss::binary_cross_entropy_with_logit(
            &rpn.logits.index_select(&sel, 0)?,
            &labels,
        )?;
        let l_rpn_box = if t.positives.is_empty() {
            Tensor::zeros((), DType::F32, dev)?
        } else {
            let pos = Tensor::from_vec(t.positives.clone(), t.positives.len(), dev)?;
            let target = Tensor::from_vec(
                t.deltas.iter().flatten().copied().collect::<Vec<f32>>(),
                (t.positives.len(), 4),
                dev,
            )?;
            (smooth_l1_sum(&rpn.deltas.index_select(&pos, 0)?, &target, 1.0 / 9.0)? / n_sampled)?
        };
        // Proposals come from the current RPN, without gradient (as in Faster R-CNN's
        // approximate joint training).
        let logits_v: Vec<f32> = rpn.logits.detach().to_vec1()?;
        let deltas_v: Vec<f32> = rpn.deltas.detach().flatten_all()?.to_vec1()?;
        let (props, _) = proposals(
            net,
            &logits_v,
            &deltas_v,
            &anchors,
            sample.width,
            sample.height,
            cfg.train_pre_nms,
            cfg.train_post_nms,
        );
        let rt = roi_targets(
            &props,
            &others,
            &gts,
            &gt_classes,
            cfg.roi_batch,
            cfg.roi_fg_fraction,
            cfg.roi_fg_iou,
            &rcfg.box_weights,
            rng,
        );
        let feats = net.roi_features(&f)?;
        let (cls, bbox) = net.roi_head(&feats, fh, fw, &rt.rois)?;
        let n_rois = rt.rois.len();
        let classes = Tensor::from_vec(rt.classes.clone(), n_rois, dev)?;
        let l_roi_cls = candle_nn::loss::cross_entropy(&cls, &classes)?;
        let l_roi_box = if rt.fg_rows.is_empty() {
            Tensor::zeros((), DType::F32, dev)?
        } else {
            let k = rcfg.num_classes as u32;
            let rows: Vec<u32> = rt
                .fg_rows
                .iter()
                .zip(&rt.fg_classes)
                .map(|(&r, &c)| r * k + c)
                .collect();
            let rows_t = Tensor::from_vec(rows, rt.fg_rows.len(), dev)?;
            let pred = bbox
                .reshape((n_rois * rcfg.num_classes, 4))?
                .index_select(&rows_t, 0)?;
            let target = Tensor::from_vec(
                rt.deltas.iter().flatten().copied().collect::<Vec<f32>>(),
                (rt.fg_rows.len(), 4),
                dev,
            )?;
            (smooth_l1_sum(&pred, &target, 1.0 / 9.0)? / n_rois as f64)?
        };
        let q_loss = (((&l_rpn_cls + &l_rpn_box)? + &l_roi_cls)? + &l_roi_box)?;
        parts.rpn_cls += l_rpn_cls.to_scalar::<f32>()?;
        parts.rpn_box += l_rpn_box.to_scalar::<f32>()?;
        parts.roi_cls += l_roi_cls.to_scalar::<f32>()?;
        parts.roi_box += l_roi_box.to_scalar::<f32>()?;
        total = Some(match total {
            None => q_loss,
            Some(t) => (t + q_loss)?,
        });
    }
    let nq = queries.len() as f32;
    let mut total = (total.ok_or_else(|| TrainError::BadSample("no query".into()))? / nq as f64)?;
    let aux_loss = aux.map(|a| a.loss(&fc, sample, net.config.trunk.stride()));
    if let Some(l) = aux_loss.transpose()?.flatten() {
        parts.aux_seg = l.to_scalar::<f32>()?;
        total = (total + (l * cfg.aux_seg_weight as f64)?)?;
    }
    parts.rpn_cls /= nq;
    parts.rpn_box /= nq;
    parts.roi_cls /= nq;
    parts.roi_box /= nq;
    parts.total = total.to_scalar::<f32>()?;
    Ok((total, parts))
}

/// SGD with momentum and weight decay (PyTorch's form: v ← μv + g + λp, p ← p − ηv), written over
/// our parameters because `candle_nn::SGD` has no momentum. Buffers are detached so the graph
/// does not grow across steps.
pub struct Sgd {
    pub momentum: BTreeMap<String, Tensor>,
}

fn decays(name: &str) -> bool {
    // Weights of convolutions and linear layers; not biases, not BatchNorm affine parameters.
    name.ends_with(".weight") && !is_bn_name(name)
}

fn is_bn_name(name: &str) -> bool {
    let stem = name.rsplit_once('.').map(|(s, _)| s).unwrap_or(name);
    let last = stem.rsplit('.').next().unwrap_or(stem);
    last.starts_with("bn") || stem.ends_with("downsample.1")
}

impl Sgd {
    pub fn new() -> Self {
        Self {
            momentum: BTreeMap::new(),
        }
    }

    /// One update; returns the gradient norm before clipping, or an error if it is not finite
    /// (then nothing is updated).
    pub fn step(
        &mut self,
        vars: &BTreeMap<String, Var>,
        grads: &candle_core::backprop::GradStore,
        cfg: &TrainConfig,
        lr: f64,
    ) -> Result<f32> {
        let mut sq = 0.0f64;
        let mut present = Vec::new();
        for (name, var) in vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
                present.push((name, var, g));
            }
        }
        let norm = sq.sqrt();
        if !norm.is_finite() {
            return Ok(f32::NAN);
        }
        let scale = if norm > cfg.clip_grad_norm {
            cfg.clip_grad_norm / norm
        } else {
            1.0
        };
        for (name, var, g) in present {
            let p = var.as_tensor();
            let mut g = (g * scale)?;
            if decays(name) {
                g = (g + (p * cfg.weight_decay)?)?;
            }
            let v = match self.momentum.get(name) {
                Some(v) => ((v * cfg.momentum)? + g)?,
                None => g,
            }
            .detach();
            var.set(&(p - (&v * lr)?)?.detach())?;
            self.momentum.insert(name.clone(), v);
        }
        Ok(norm as f32)
    }
}

impl Default for Sgd {
    fn default() -> Self {
        Self::new()
    }
}

/// The JSON beside a checkpoint.
#[derive(Serialize, Deserialize)]
struct CheckpointState {
    iteration: u64,
    train: TrainConfig,
    model_toml: String,
}

pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const STATE_FILE: &str = "checkpoint.json";
pub const LOG_FILE: &str = "train_log.jsonl";

/// Where `keep_checkpoints` puts the model of the checkpoint at `iteration`.
pub fn kept_checkpoint_dir(out: &Path, iteration: u64) -> PathBuf {
    out.join(format!("iter-{iteration:06}"))
}

/// Write `model.toml` + `model.safetensors` (the runtime's files) into `dir`.
pub fn export_model(net: &Network, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let tensors: HashMap<String, Tensor> = net.params.export().into_iter().collect();
    write_atomic(dir, "model.safetensors", |p| {
        candle_core::safetensors::save(&tensors, p).map_err(|e| io_err(p, e))
    })?;
    write_atomic(dir, "model.toml", |p| {
        std::fs::write(p, net.config.to_toml_string()).map_err(|e| io_err(p, e))
    })
}

/// Load the runtime's files from `dir` into a fresh network.
pub fn load_model(dir: &Path) -> Result<Network> {
    let cfg = ModelConfig::load(&dir.join("model.toml"))
        .map_err(|e| TrainError::Unsupported(e.to_string()))?;
    let net = Network::new(&cfg, 0)?;
    init_from(&net, dir)?;
    Ok(net)
}

/// Overwrite `net`'s weights with those of the model directory `dir` (its `model.safetensors`).
/// Every tensor must be there with `net`'s shape; the architecture file is not compared, so a
/// stride-16 model can start a stride-8 run.
pub fn init_from(net: &Network, dir: &Path) -> Result<()> {
    let path = dir.join("model.safetensors");
    let tensors =
        candle_core::safetensors::load(&path, &net.device).map_err(|e| io_err(&path, e))?;
    net.params
        .import(&tensors.into_iter().collect(), &path.display().to_string())
}

fn write_atomic(dir: &Path, name: &str, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = dir.join(format!(".{name}.tmp"));
    write(&tmp)?;
    let dst = dir.join(name);
    std::fs::rename(&tmp, &dst).map_err(|e| io_err(&dst, e))
}

fn params_finite(net: &Network) -> Result<bool> {
    for t in net.params.export().values() {
        let s = t.sum_all()?.to_scalar::<f32>()?;
        if !s.is_finite() {
            return Ok(false);
        }
    }
    Ok(true)
}

fn save_checkpoint(
    net: &Network,
    aux: Option<&AuxSeg>,
    sgd: &Sgd,
    cfg: &TrainConfig,
    dir: &Path,
    iteration: u64,
) -> Result<()> {
    let mut tensors: HashMap<String, Tensor> = net.params.export().into_iter().collect();
    for (k, v) in aux.iter().flat_map(|a| a.vars.iter()) {
        tensors.insert(k.clone(), v.as_tensor().detach());
    }
    for (k, v) in &sgd.momentum {
        tensors.insert(format!("momentum.{k}"), v.clone());
    }
    write_atomic(dir, CHECKPOINT_FILE, |p| {
        candle_core::safetensors::save(&tensors, p).map_err(|e| io_err(p, e))
    })?;
    let state = CheckpointState {
        iteration,
        train: cfg.clone(),
        model_toml: net.config.to_toml_string(),
    };
    let json = serde_json::to_string_pretty(&state).map_err(|e| io_err(dir, e))?;
    write_atomic(dir, STATE_FILE, |p| {
        std::fs::write(p, json).map_err(|e| io_err(p, e))
    })?;
    export_model(net, dir)
}

/// Restore parameters and momentum from `dir`; returns the iteration to continue from.
pub fn load_checkpoint(net: &Network, sgd: &mut Sgd, dir: &Path) -> Result<u64> {
    let ck = |why: String| TrainError::Checkpoint {
        path: dir.display().to_string(),
        why,
    };
    let state_path = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&state_path).map_err(|e| io_err(&state_path, e))?;
    let state: CheckpointState =
        serde_json::from_str(&text).map_err(|e| ck(format!("{STATE_FILE}: {e}")))?;
    let saved = ModelConfig::from_toml_str(&state.model_toml).map_err(|e| ck(e.to_string()))?;
    if saved != net.config {
        return Err(ck(
            "the checkpoint was trained with a different model config".into(),
        ));
    }
    let path = dir.join(CHECKPOINT_FILE);
    let tensors: BTreeMap<String, Tensor> = candle_core::safetensors::load(&path, &net.device)
        .map_err(|e| io_err(&path, e))?
        .into_iter()
        .collect();
    net.params.import(&tensors, &path.display().to_string())?;
    sgd.momentum = tensors
        .iter()
        .filter_map(|(k, v)| {
            k.strip_prefix("momentum.")
                .map(|n| (n.to_string(), v.clone()))
        })
        .collect();
    Ok(state.iteration)
}

/// Restore the auxiliary head from a checkpoint (a run that turned it on later starts it fresh).
fn load_aux(aux: &AuxSeg, dir: &Path) -> Result<()> {
    let path = dir.join(CHECKPOINT_FILE);
    let tensors = candle_core::safetensors::load(&path, aux.vars["aux_seg.bias"].device())
        .map_err(|e| io_err(&path, e))?;
    for (name, var) in &aux.vars {
        if let Some(t) = tensors.get(name) {
            var.set(t)?;
        }
    }
    Ok(())
}

/// Where a run keeps its files.
pub struct RunDir {
    pub dir: PathBuf,
}

impl RunDir {
    pub fn has_checkpoint(&self) -> bool {
        self.dir.join(STATE_FILE).exists()
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_weights_give_objects_and_table_half_each() {
        let w = balanced_cell_weights(&[0, 0, 0, 0, 0, 0, 3, 5]);
        assert!(w[..6].iter().all(|&x| (x - 0.5 / 6.0).abs() < 1e-7));
        assert!(w[6..].iter().all(|&x| (x - 0.25).abs() < 1e-7));
        let table_only = balanced_cell_weights(&[0; 4]);
        assert!(table_only.iter().all(|&x| (x - 0.25).abs() < 1e-7));
        let objects_only = balanced_cell_weights(&[2, 7]);
        assert!(objects_only.iter().all(|&x| (x - 0.5).abs() < 1e-7));
    }

    /// A 40 × 30 scene with a cup (label 3) in a box and a knife (label 4) at the right edge.
    /// The weighted loss against a naive per-cell log-softmax, on a 2 × 3 map with two object cells.
    #[test]
    fn aux_loss_matches_a_naive_weighted_cross_entropy() -> Result<()> {
        let dev = candle_core::Device::Cpu;
        let (c, fh, fw, stride) = (4usize, 2usize, 3usize, 2usize);
        let aux = AuxSeg::new(c, 7, &dev)?;
        let fc_vals: Vec<f32> = (0..c * fh * fw)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) / 3.0)
            .collect();
        let fc = Tensor::from_vec(fc_vals.clone(), (1, c, fh, fw), &dev)?;
        let (width, height) = (fw * stride, fh * stride);
        let mut labels = vec![0u8; width * height];
        labels[stride / 2 * width + stride / 2] = 4; // cell (0, 0)
        labels[(stride + stride / 2) * width + 2 * stride + stride / 2] = 8; // cell (1, 2)
        let sample = Sample {
            width,
            height,
            rgb: vec![0.0; width * height * 3],
            queries: Vec::new(),
            labels,
        };
        let got = aux
            .loss(&fc, &sample, stride)?
            .expect("labels given")
            .to_scalar::<f32>()?;
        let w = aux.vars["aux_seg.weight"].as_tensor().to_vec2::<f32>()?;
        let b = aux.vars["aux_seg.bias"].as_tensor().to_vec1::<f32>()?;
        let targets = [4usize, 0, 0, 0, 0, 8];
        let mut want = 0.0f64;
        for (cell, &t) in targets.iter().enumerate() {
            let logits: Vec<f64> = (0..AuxSeg::CLASSES)
                .map(|k| {
                    b[k] as f64
                        + (0..c)
                            .map(|ch| w[k][ch] as f64 * fc_vals[ch * fh * fw + cell] as f64)
                            .sum::<f64>()
                })
                .collect();
            let lse = logits.iter().map(|l| l.exp()).sum::<f64>().ln();
            let weight = if t == 0 { 0.5 / 4.0 } else { 0.5 / 2.0 };
            want += weight * (lse - logits[t]);
        }
        assert!(
            (got as f64 - want).abs() < 1e-5 * want.abs().max(1.0),
            "{got} vs {want}"
        );
        Ok(())
    }
}
