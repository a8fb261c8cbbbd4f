//! The `sketchgrasp train` command (also the `sketchgrasp-train` binary): train the network with
//! candle and write the files the runtime loads.
//!
//! Data: `--data synthetic:SEED` draws synthetic-world scenes and train-split sketches from SEED
//! on the fly (what a CPU run wants: no dataset on disk); `--data DIR` reads a VMRD-layout dataset
//! (`sketchgrasp world generate` writes one); `--data toy:SEED` is a tiny stand-in world for smoke
//! runs. Either sketch encoder of the config trains: the GCN or the image variant (`sketch.kind`,
//! e.g. `models/default/image-sketch.toml`).
//! `--pretrain-sketch N` first trains the sketch encoder alone as a category classifier,
//! `--pretrain-trunk N` the trunk alone on object crops (synthetic data);
//! `--init-from DIR` instead starts from trained weights (fine-tuning, e.g. at stride 8).
//! `--human-sketches SHARE`, `--augment-sketches` and `--pretrain-others` train with real human
//! sketches (`sketchgrasp_world::human`) beside or instead of generated ones; `--distill-sketch N`
//! (with `--init-from`) then teaches the loaded sketch encoder to put human sketches where its
//! generated ones of the same category are, changing nothing else (`crate::distill`).
//! Two optional levers, measured in `models/default/MODEL_CARD.md`: `--other-negatives` (the other
//! objects' grasps as background ROIs) and `--aux-seg W` (a training-only per-cell category head).
//! `--out` receives `model.toml` + `model.safetensors` (the
//! runtime's pair), `checkpoint.safetensors` + `checkpoint.json` (resume state, every
//! `--checkpoint-every` iterations), `train_log.jsonl` (one line per iteration), `train.json` (the
//! hyper-parameters) and `eval.json` (testA / testB at the end); with `--keep-checkpoints` also
//! each checkpoint's model in `iter-NNNNNN/` (for `sketchgrasp average`).

use crate::data::DataSource;
use crate::dataset_data::DatasetSource;
use crate::net::Network;
use crate::pretrain;
use crate::toy::ToySource;
use crate::trainer::{self, TrainConfig};
use crate::world_data::{SketchMix, WorldSource};
use crate::world_eval;
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use sketchgrasp_model::config::ModelConfig;
use std::path::PathBuf;

/// Arguments of `sketchgrasp train`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Training data: `synthetic:SEED` (scenes generated on the fly), a VMRD-layout dataset
    /// directory (e.g. from `sketchgrasp world generate`; its `trainval` images and train
    /// sketches), or `toy:SEED`.
    #[arg(long)]
    data: String,
    /// The architecture (`model.toml`); its `input` size is the training image size.
    #[arg(long)]
    config: PathBuf,
    /// Output directory for weights, checkpoints and logs.
    #[arg(long)]
    out: PathBuf,
    /// Few-shot: use only this many train sketches per category (the first K of the human
    /// train split, and generated sketch indices 0..K).
    #[arg(long)]
    sketches_per_class: Option<u64>,
    /// Share of training sketches (queries and the sketch pretraining's eight categories)
    /// drawn from the real human sketches' train split; the rest are generated (synthetic data).
    #[arg(long, default_value_t = 0.0, value_name = "SHARE")]
    human_sketches: f32,
    /// Augment every training sketch the way people draw: strokes dropped, cut short or drawn
    /// twice, stroke order shuffled, a shaky hand, rotation, scale and shear (synthetic data).
    #[arg(long)]
    augment_sketches: bool,
    /// The sketch pretraining also classifies the 18 other Quick, Draw! categories' human
    /// sketches (synthetic data), to learn how people draw before the eight categories.
    #[arg(long)]
    pretrain_others: bool,
    #[arg(long, default_value_t = 10_000)]
    iterations: u64,
    /// Continue from the checkpoint in `--out`.
    #[arg(long)]
    resume: bool,
    /// Compute threads for candle.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    #[arg(long, default_value_t = 0.01)]
    lr: f64,
    /// Multiply the learning rate by --lr-gamma every this many iterations.
    #[arg(long, default_value_t = 2000)]
    lr_step: u64,
    /// The step schedule's factor.
    #[arg(long, default_value_t = 0.75)]
    lr_gamma: f64,
    #[arg(long, default_value_t = 500)]
    checkpoint_every: u64,
    /// Seed of the weight initialisation and the sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Evaluation scenes per test split at the end (0 skips the evaluation); a dataset
    /// directory is evaluated on its `test` image set instead.
    #[arg(long, default_value_t = 200)]
    eval_scenes: usize,
    /// ROI head samples per query (the paper's 512; fewer is much cheaper on a CPU).
    #[arg(long, default_value_t = 512)]
    roi_batch: usize,
    /// Sketch queries trained per scene; they share one trunk pass.
    #[arg(long, default_value_t = 2)]
    queries_per_image: usize,
    /// Add the other objects' grasp boxes to each query's ROI batch as background (hard
    /// negatives for the sketch grounding).
    #[arg(long)]
    other_negatives: bool,
    /// Box IoU from which a sampled ROI is foreground for the ROI head (the paper's 0.5); a
    /// higher one keeps only well-placed ROIs as grasps, so the score favours them.
    #[arg(long, default_value_t = 0.5)]
    roi_fg_iou: f32,
    /// Objects per training scene, `MIN-MAX` (synthetic data only; the world's default is 1-6,
    /// and evaluation scenes keep it). More objects give each query more distractors.
    #[arg(long, value_parser = parse_object_range)]
    scene_objects: Option<(usize, usize)>,
    /// Weight of an auxiliary loss that trains the trunk to name the category seen in each Fc
    /// cell (from the synthetic world's masks; a training-only head, never exported); 0 is off.
    #[arg(long, default_value_t = 0.0)]
    aux_seg: f32,
    /// Linear learning-rate warm-up, in iterations.
    #[arg(long, default_value_t = 500)]
    warmup: u64,
    /// Pretrain the sketch encoder as a category classifier for this many steps before the
    /// detection loss (fresh runs only; 0 = end to end from the start).
    #[arg(long, default_value_t = 0)]
    pretrain_sketch: u64,
    /// Cosine margin of the sketch pretraining's classifier (CosFace, e.g. 0.35): pushes the
    /// categories apart in angle. 0 keeps the plain linear classifier.
    #[arg(long, default_value_t = 0.0)]
    pretrain_sketch_margin: f32,
    /// Pretrain the trunk as a category classifier on object crops for this many steps before
    /// the detection loss (fresh runs only, data with masks; 0 = off).
    #[arg(long, default_value_t = 0)]
    pretrain_trunk: u64,
    /// Object crops per trunk-pretraining step.
    #[arg(long, default_value_t = 16)]
    pretrain_trunk_batch: usize,
    /// Distil the sketch encoder of the `--init-from` model for this many steps: human sketches
    /// are taught to give the loaded encoder's mean Fs of generated sketches of their category,
    /// generated ones to keep their Fs; nothing else changes (synthetic data; after the sketch
    /// pretraining if both are asked). With `--iterations 0` the distilled model is written to
    /// `--out` at once.
    #[arg(long, default_value_t = 0)]
    distill_sketch: u64,
    /// Human (and as many generated) sketches per category in each distillation step.
    #[arg(long, default_value_t = 8)]
    distill_batch: usize,
    /// Weight of the generated sketches' term in the distillation (keeping their Fs, which the
    /// detector was trained on) against the human sketches' term.
    #[arg(long, default_value_t = 4.0)]
    distill_keep: f32,
    /// Only evaluate the model in `--out` (no training).
    #[arg(long)]
    eval_only: bool,
    /// Start a fresh run from the weights in this model directory (its `model.safetensors`;
    /// every tensor name and shape must match `--config`, which may differ in shape-free
    /// settings such as `trunk.output_stride` or the decode). Skips the trunk pretraining; the
    /// sketch pretraining runs when `--pretrain-sketch` asks, from the loaded sketch encoder.
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Also keep each checkpoint's model in `OUT/iter-NNNNNN/` (7 MB each for the default
    /// model), to pick one on a validation set or average several with `sketchgrasp average`.
    #[arg(long)]
    keep_checkpoints: bool,
}

/// `MIN-MAX`, e.g. `3-6`.
fn parse_object_range(s: &str) -> Result<(usize, usize), String> {
    let parse = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| format!("`{s}`: expected MIN-MAX, e.g. 3-6"))
    };
    match s.split_once('-') {
        Some((a, b)) => Ok((parse(a)?, parse(b)?)),
        None => Err(format!("`{s}`: expected MIN-MAX, e.g. 3-6")),
    }
}

enum Data {
    World(WorldSource),
    Dataset(DatasetSource, PathBuf),
    Toy(ToySource),
}

/// Train (or with `--eval-only`, evaluate) as the arguments say.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.threads == 0 {
        bail!("--threads must be at least 1");
    }
    if !(args.pretrain_sketch_margin.is_finite()
        && (0.0..1.0).contains(&args.pretrain_sketch_margin))
    {
        bail!(
            "--pretrain-sketch-margin must lie in [0, 1), got {}",
            args.pretrain_sketch_margin
        );
    }
    if !(args.distill_keep.is_finite() && args.distill_keep >= 0.0) {
        bail!(
            "--distill-keep must be a number ≥ 0, got {}",
            args.distill_keep
        );
    }
    if !(args.roi_fg_iou > 0.0 && args.roi_fg_iou < 1.0) {
        bail!("--roi-fg-iou must lie in (0, 1), got {}", args.roi_fg_iou);
    }
    if !(args.lr_gamma.is_finite() && args.lr_gamma > 0.0) {
        bail!(
            "--lr-gamma must be a positive number, got {}",
            args.lr_gamma
        );
    }
    // Before the pretraining stages, which would otherwise run first and be thrown away.
    if !args.resume && args.out.join(trainer::STATE_FILE).exists() {
        bail!(
            "{} already holds a checkpoint: pass --resume to continue it, or choose a new output \
             directory",
            args.out.display()
        );
    }
    // candle's CPU kernels size their thread pools from this variable.
    std::env::set_var("RAYON_NUM_THREADS", args.threads.to_string());
    let config = ModelConfig::load(&args.config)?;
    let (w, h) = (config.input.width, config.input.height);
    let as_dir = PathBuf::from(&args.data);
    let mut data = if as_dir.is_dir() {
        let d = DatasetSource::open(
            &as_dir,
            args.seed,
            args.sketches_per_class,
            &config.sketch,
            w,
            h,
        )
        .with_context(|| format!("--data {}", as_dir.display()))?;
        eprintln!(
            "training on {} ({} trainval images)",
            as_dir.display(),
            d.num_images()
        );
        Data::Dataset(d, as_dir)
    } else {
        let (kind, seed) = args.data.split_once(':').with_context(|| {
            format!(
                "--data `{}`: not a directory, and not synthetic:SEED or toy:SEED",
                args.data
            )
        })?;
        let seed: u64 = seed
            .parse()
            .with_context(|| format!("--data `{}`: SEED must be an integer", args.data))?;
        match kind {
            "synthetic" => {
                let world = WorldSource::new(
                    sketchgrasp_world::SceneConfig::with_size(w as u32, h as u32),
                    seed,
                    args.sketches_per_class,
                    &config.sketch,
                );
                let world = world
                    .with_sketch_mix(SketchMix {
                        human: args.human_sketches,
                        augment: args.augment_sketches,
                        pretrain_others: args.pretrain_others,
                    })
                    .context("--human-sketches")?;
                Data::World(match args.scene_objects {
                    Some((min, max)) => world
                        .with_train_objects(min, max)
                        .context("--scene-objects")?,
                    None => world,
                })
            }
            "toy" => Data::Toy(ToySource {
                width: w,
                height: h,
                seed,
            }),
            other => bail!(
                "--data `{other}:…`: unknown source (synthetic:SEED, toy:SEED or a dataset directory)"
            ),
        }
    };
    if args.scene_objects.is_some() && !matches!(data, Data::World(_)) {
        bail!("--scene-objects needs synthetic data (--data synthetic:SEED)");
    }
    if (args.human_sketches > 0.0 || args.augment_sketches || args.pretrain_others)
        && !matches!(data, Data::World(_))
    {
        bail!(
            "--human-sketches, --augment-sketches and --pretrain-others need synthetic data \
             (--data synthetic:SEED)"
        );
    }
    if args.distill_sketch > 0 && (args.init_from.is_none() || !matches!(data, Data::World(_))) {
        bail!(
            "--distill-sketch needs --init-from (its sketch encoder is the teacher) and synthetic \
             data (--data synthetic:SEED)"
        );
    }
    let cfg = TrainConfig {
        iterations: args.iterations,
        seed: args.seed,
        lr: args.lr,
        lr_step: args.lr_step,
        lr_gamma: args.lr_gamma,
        checkpoint_every: args.checkpoint_every.max(1),
        roi_batch: args.roi_batch.max(1),
        queries_per_image: args.queries_per_image.max(1),
        warmup: args.warmup,
        sketch_pretrain_steps: args.pretrain_sketch,
        sketch_pretrain_margin: args.pretrain_sketch_margin,
        trunk_pretrain_steps: args.pretrain_trunk,
        roi_other_negatives: args.other_negatives,
        roi_fg_iou: args.roi_fg_iou,
        aux_seg_weight: args.aux_seg,
        keep_checkpoints: args.keep_checkpoints,
        ..TrainConfig::default()
    };
    let net = Network::new(&config, args.seed)?;
    if args.eval_only {
        let loaded = trainer::load_model(&args.out)?;
        return evaluate(&loaded, &data, &args);
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let meta = serde_json::json!({
        "train": &cfg,
        "data": &args.data,
        "sketches_per_class": args.sketches_per_class,
        "scene_objects": args.scene_objects.map(|(min, max)| [min, max]),
        "human_sketches": args.human_sketches,
        "augment_sketches": args.augment_sketches,
        "pretrain_others": args.pretrain_others,
        "threads": args.threads,
        "init_from": args.init_from.as_ref().map(|p| p.display().to_string()),
        "distill_sketch": args.distill_sketch,
        "distill_batch": args.distill_batch,
        "distill_keep": args.distill_keep,
    });
    std::fs::write(
        args.out.join("train.json"),
        serde_json::to_string_pretty(&meta)?,
    )?;

    let bar = ProgressBar::new(cfg.iterations);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}] {per_sec} {msg}",
        )
        .expect("a valid template"),
    );
    let mut smoothed: Option<[f32; 5]> = None;
    let mut on_step = |r: &trainer::StepReport| {
        let l = r.loss;
        let now = [l.total, l.rpn_cls, l.rpn_box, l.roi_cls, l.roi_box];
        let s = smoothed.get_or_insert(now);
        for (a, b) in s.iter_mut().zip(now) {
            *a = 0.95 * *a + 0.05 * b;
        }
        bar.set_position(r.iteration);
        bar.set_message(format!(
            "loss {:.3} (rpn {:.3}/{:.3} roi {:.3}/{:.3}) lr {:.2e}",
            s[0], s[1], s[2], s[3], s[4], r.lr
        ));
        if !bar.is_hidden() {
            return;
        }
        // Not a terminal (a background run logging to a file): a plain line now and then.
        if r.iteration.is_multiple_of(50) {
            eprintln!(
                "it {} loss {:.3} (rpn {:.3}/{:.3} roi {:.3}/{:.3}) lr {:.2e} {:.2}s/it",
                r.iteration, s[0], s[1], s[2], s[3], s[4], r.lr, r.seconds
            );
        }
    };
    let source: &mut dyn DataSource = match &mut data {
        Data::World(w) => w,
        Data::Dataset(d, _) => d,
        Data::Toy(t) => t,
    };
    let fresh = !(args.resume && args.out.join(trainer::STATE_FILE).exists());
    if let (true, Some(dir)) = (fresh, &args.init_from) {
        trainer::init_from(&net, dir).context("--init-from")?;
        eprintln!("initialised from {}", dir.display());
    }
    // The teacher is the encoder as loaded, before the sketch pretraining moves it.
    let teacher = match (&args.init_from, fresh && args.distill_sketch > 0) {
        (Some(dir), true) => Some(
            crate::distill::Teacher::capture(&net, &*source, cfg.seed)?
                .with_frozen(trainer::load_model(dir).context("--distill-sketch's teacher")?),
        ),
        _ => None,
    };
    if fresh && cfg.sketch_pretrain_steps > 0 {
        let per_class = cfg.sketch_bn_batch.div_ceil(8).max(4);
        let stage = PretrainStage {
            name: "sketch pretraining",
            done: "sketch encoder pretrained",
            skipped: "--pretrain-sketch: this data source has no labelled sketches; skipped",
            steps: cfg.sketch_pretrain_steps,
        };
        stage.run(|on_step| pretrain::pretrain_sketch(&net, &*source, &cfg, per_class, on_step))?;
    }
    if fresh && args.init_from.is_none() && cfg.trunk_pretrain_steps > 0 {
        let batch = args.pretrain_trunk_batch.max(1);
        let stage = PretrainStage {
            name: "trunk pretraining",
            done: "trunk pretrained",
            skipped: "--pretrain-trunk: this data source has no object masks; skipped",
            steps: cfg.trunk_pretrain_steps,
        };
        stage.run(|on_step| pretrain::pretrain_trunk(&net, &mut *source, &cfg, batch, on_step))?;
    }
    if let Some(teacher) = &teacher {
        distill(&net, teacher, &*source, &cfg, &args)?;
        if cfg.iterations == 0 {
            trainer::export_model(&net, &args.out)?;
            eprintln!("distilled model written to {}", args.out.display());
            return evaluate(&net, &data, &args);
        }
    }
    trainer::train(&net, source, &cfg, &args.out, args.resume, &mut on_step)?;
    bar.finish();
    evaluate(&net, &data, &args)
}

/// The `--distill-sketch` stage with a progress bar and a line per report.
fn distill(
    net: &Network,
    teacher: &crate::distill::Teacher,
    source: &dyn DataSource,
    cfg: &TrainConfig,
    args: &Args,
) -> anyhow::Result<()> {
    let pbar = ProgressBar::new(args.distill_sketch);
    let mut line = |r: &crate::distill::DistillReport| {
        pbar.set_position(r.step);
        let text = format!(
            "sketch distillation step {}: loss {:.4}, held-out human accuracy {:.3} (per-category \
             mean {:.3}), generated drift {:.4}",
            r.step, r.loss, r.human_accuracy, r.human_category_mean, r.generated_drift
        );
        pbar.println(&text);
        if pbar.is_hidden() {
            eprintln!("{text}");
        }
    };
    let settings = crate::distill::DistillSettings {
        steps: args.distill_sketch,
        per_class: args.distill_batch.max(1),
        keep: args.distill_keep,
    };
    let last = crate::distill::distill_sketch(net, teacher, source, cfg, settings, &mut line)?;
    pbar.finish();
    if last.is_none() {
        eprintln!("--distill-sketch: this data source has no held-out human sketches; skipped");
    }
    Ok(())
}

/// One pretraining stage's progress: a bar on a terminal, a plain line every 50 steps otherwise,
/// and a closing line with the last batch's loss and accuracy.
struct PretrainStage {
    name: &'static str,
    done: &'static str,
    skipped: &'static str,
    steps: u64,
}

impl PretrainStage {
    fn run(
        &self,
        stage: impl FnOnce(&mut dyn FnMut(u64, f32, f32)) -> crate::error::Result<Option<(f32, f32)>>,
    ) -> anyhow::Result<()> {
        let pbar = ProgressBar::new(self.steps);
        let last = stage(&mut |step, loss, acc| {
            pbar.set_position(step);
            pbar.set_message(format!("{}: loss {loss:.3} accuracy {acc:.2}", self.name));
            if pbar.is_hidden() && step.is_multiple_of(50) {
                eprintln!("{} step {step} loss {loss:.3} accuracy {acc:.2}", self.name);
            }
        })?;
        pbar.finish();
        match last {
            Some((loss, acc)) => eprintln!(
                "{}: {} steps, last loss {loss:.3}, batch accuracy {acc:.2}",
                self.done, self.steps
            ),
            None => eprintln!("{}", self.skipped),
        }
        Ok(())
    }
}

fn evaluate(net: &Network, data: &Data, args: &Args) -> anyhow::Result<()> {
    if args.eval_scenes == 0 {
        return Ok(());
    }
    if net.config.inference.mirror {
        eprintln!(
            "note: this evaluation runs the candle network on one view; `sketchgrasp eval` runs \
             the model as model.toml says, with its mirrored view"
        );
    }
    let mut rows = Vec::new();
    println!("split  queries  R@1    R@3    R@5    R@10   P@1    P@10");
    for split in [
        sketchgrasp_world::SketchSplit::TestA,
        sketchgrasp_world::SketchSplit::TestB,
    ] {
        let r = match data {
            Data::World(world) => world_eval::evaluate(net, world, split, args.eval_scenes)?,
            Data::Dataset(_, root) => world_eval::evaluate_dataset(net, root, split)?,
            Data::Toy(_) => return Ok(()),
        };
        let m = &r.metrics;
        println!(
            "{:<6} {:>7}  {:.3}  {:.3}  {:.3}  {:.3}  {:.3}  {:.3}",
            r.split,
            m.queries,
            m.recall[0],
            m.recall[1],
            m.recall[2],
            m.recall[3],
            m.precision[0],
            m.precision[3]
        );
        rows.push(r);
    }
    std::fs::write(
        args.out.join("eval.json"),
        serde_json::to_string_pretty(&rows)?,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{parse_object_range, run, Args};
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        args: Args,
    }

    /// `train --data toy:1 --config none.toml --out OUT EXTRA...`, parsed and run: its error.
    fn train_error(out: &str, extra: &[&str]) -> String {
        let argv = [
            "train",
            "--data",
            "toy:1",
            "--config",
            "none.toml",
            "--out",
            out,
        ];
        let wrap = Wrap::try_parse_from(argv.iter().chain(extra)).unwrap();
        run(wrap.args).unwrap_err().to_string()
    }

    #[test]
    fn a_margin_outside_zero_to_one_is_refused_by_name() {
        for bad in ["1.5", "-0.1", "NaN"] {
            let margin = format!("--pretrain-sketch-margin={bad}");
            let e = train_error("none", &[margin.as_str()]);
            assert!(e.contains("--pretrain-sketch-margin"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_used_output_directory_is_refused_before_any_pretraining() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(crate::trainer::STATE_FILE), "{}").unwrap();
        let out = dir.path().display().to_string();
        let e = train_error(&out, &["--pretrain-sketch", "400"]);
        assert!(
            e.contains("already holds a checkpoint") && e.contains("--resume"),
            "{e}"
        );
    }

    #[test]
    fn object_ranges_parse_and_bad_ones_say_the_form() {
        assert_eq!(parse_object_range("3-6"), Ok((3, 6)));
        assert_eq!(parse_object_range(" 2 - 4 "), Ok((2, 4)));
        for bad in ["3", "3..6", "a-6", "-"] {
            let e = parse_object_range(bad).unwrap_err();
            assert!(e.contains("MIN-MAX"), "{bad}: {e}");
        }
    }
}
