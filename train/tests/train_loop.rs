//! The training loop end to end on the toy world: loss falls, checkpoints resume exactly, a NaN
//! stops training keeping the last good checkpoint, exported weights load back, and gradients
//! agree with finite differences.

mod common;

use common::{chain, max_abs_diff, toy, toy_detector};
use rand::SeedableRng;
use sketchgrasp_model::config::ModelConfig;
use sketchgrasp_train::data::{Augment, DataSource, Sample};
use sketchgrasp_train::net::Network;
use sketchgrasp_train::pretrain;
use sketchgrasp_train::toy::ToySource;
use sketchgrasp_train::trainer::{self, scene_loss, TrainConfig};
use sketchgrasp_train::TrainError;

/// The toy detector with a GCN of hidden width 16.
fn tiny_config() -> ModelConfig {
    let mut c = toy_detector();
    c.sketch.hidden = 16;
    c
}

fn tiny_train(iterations: u64) -> TrainConfig {
    TrainConfig {
        iterations,
        lr: 0.01,
        warmup: 5,
        lr_step: 1000,
        rpn_batch: 64,
        roi_batch: 64,
        train_pre_nms: 200,
        train_post_nms: 50,
        checkpoint_every: 10,
        augment: Augment {
            flip: 0.0,
            ..Augment::default()
        },
        ..TrainConfig::default()
    }
}

/// A copy of every parameter: `Params::export` shares the variables' storage, which the
/// optimiser overwrites in place.
fn snapshot(net: &Network) -> std::collections::BTreeMap<String, candle_core::Tensor> {
    net.params
        .export()
        .into_iter()
        .map(|(k, t)| (k, t.copy().unwrap()))
        .collect()
}

/// Every parameter outside the sketch encoder equals its value in `before`.
fn assert_only_the_sketch_encoder_changed(
    before: &std::collections::BTreeMap<String, candle_core::Tensor>,
    net: &Network,
    stage: &str,
) {
    let after = net.params.export();
    for (name, t) in before.iter().filter(|(n, _)| !n.starts_with("sketch.")) {
        let diff: f32 = (t - &after[name])
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert_eq!(diff, 0.0, "{name} changed during {stage}");
    }
}

#[test]
fn loss_falls_on_the_toy_world() {
    let dir = tempfile::tempdir().unwrap();
    let net = Network::new(&tiny_config(), 1).unwrap();
    let cfg = tiny_train(60);
    let mut losses = Vec::new();
    trainer::train(&net, &mut toy(), &cfg, dir.path(), false, &mut |r| {
        losses.push(r.loss.total)
    })
    .unwrap();
    let first: f32 = losses[..10].iter().sum::<f32>() / 10.0;
    let last: f32 = losses[50..].iter().sum::<f32>() / 10.0;
    assert!(last < 0.6 * first, "loss {first} → {last}");
    let log = std::fs::read_to_string(dir.path().join(trainer::LOG_FILE)).unwrap();
    assert_eq!(log.lines().count(), 60);
    // The exported runtime files load back into the same outputs.
    let back = trainer::load_model(dir.path()).unwrap();
    let s = toy().scene(999).0;
    let g = &s.queries[0].graph;
    let a = sketchgrasp_train::infer::detect(&net, &s.rgb, 96, 64, g).unwrap();
    let b = sketchgrasp_train::infer::detect(&back, &s.rgb, 96, 64, g).unwrap();
    assert_eq!(a.rpn_logits, b.rpn_logits);
    assert_eq!(a.grasps.len(), b.grasps.len());
}

#[test]
fn kept_checkpoints_hold_the_model_of_their_iteration() {
    let dir = tempfile::tempdir().unwrap();
    let net = Network::new(&tiny_config(), 2).unwrap();
    let cfg = TrainConfig {
        keep_checkpoints: true,
        ..tiny_train(20)
    };
    trainer::train(&net, &mut toy(), &cfg, dir.path(), false, &mut |_| {}).unwrap();
    let load = |d: &std::path::Path| {
        sketchgrasp_model::Weights::load(&d.join("model.safetensors")).unwrap()
    };
    let tensor = |w: &sketchgrasp_model::Weights, name: &str| {
        let mut w = w.clone();
        let shape = w.shape(name).unwrap().to_vec();
        w.take(name, &shape).unwrap()
    };
    let at_10 = load(&trainer::kept_checkpoint_dir(dir.path(), 10));
    let at_20 = load(&trainer::kept_checkpoint_dir(dir.path(), 20));
    let last = load(dir.path());
    assert_eq!(at_20.names().count(), last.names().count());
    for name in last.names() {
        assert_eq!(tensor(&at_20, name), tensor(&last, name), "{name}");
    }
    assert_ne!(
        tensor(&at_10, "conv1.weight"),
        tensor(&last, "conv1.weight")
    );
    trainer::load_model(&trainer::kept_checkpoint_dir(dir.path(), 10)).unwrap();
}

#[test]
fn resume_continues_exactly() {
    let straight = tempfile::tempdir().unwrap();
    let split = tempfile::tempdir().unwrap();
    // `iterations` of the tiny schedule on the toy world, starting over or resuming.
    let train = |net: &Network, iterations: u64, out: &std::path::Path, resume: bool| {
        trainer::train(
            net,
            &mut toy(),
            &tiny_train(iterations),
            out,
            resume,
            &mut |_| {},
        )
    };
    let net_a = Network::new(&tiny_config(), 2).unwrap();
    train(&net_a, 20, straight.path(), false).unwrap();
    let net_b = Network::new(&tiny_config(), 2).unwrap();
    train(&net_b, 10, split.path(), false).unwrap();
    // A fresh process: new network, resume from the directory.
    let net_c = Network::new(&tiny_config(), 99).unwrap();
    train(&net_c, 20, split.path(), true).unwrap();
    let a = net_a.params.export();
    let c = net_c.params.export();
    for (name, ta) in &a {
        let diff = max_abs_diff(ta, &c[name]);
        assert!(diff < 1e-5, "{name} differs by {diff}");
    }
    // Starting over in a directory that holds a checkpoint is refused.
    let err = train(&net_c, 20, split.path(), false).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
}

/// Yields NaN pixels from one iteration on.
struct Poisoned {
    inner: ToySource,
    from: u64,
}

impl DataSource for Poisoned {
    fn sample(&mut self, iteration: u64) -> Result<Sample, TrainError> {
        let mut s = self.inner.sample(iteration)?;
        if iteration >= self.from {
            s.rgb[5] = f32::NAN;
        }
        Ok(s)
    }
}

#[test]
fn nan_loss_stops_and_keeps_the_last_good_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let net = Network::new(&tiny_config(), 4).unwrap();
    let mut src = Poisoned {
        inner: toy(),
        from: 15,
    };
    let err = trainer::train(
        &net,
        &mut src,
        &tiny_train(30),
        dir.path(),
        false,
        &mut |_| {},
    )
    .unwrap_err();
    match &err {
        TrainError::Diverged {
            iteration,
            last_good,
            ..
        } => {
            assert_eq!((*iteration, *last_good), (15, 10));
        }
        other => panic!("expected divergence, got {other}"),
    }
    assert!(err.to_string().contains("last good checkpoint"), "{err}");
    let state = std::fs::read_to_string(dir.path().join(trainer::STATE_FILE)).unwrap();
    assert!(state.contains("\"iteration\": 10"), "{state}");
    // The kept weights are finite and load.
    let back = trainer::load_model(dir.path()).unwrap();
    for (name, t) in back.params.export() {
        let s = t.sum_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(s.is_finite(), "{name}");
    }
}

#[test]
fn gradients_match_finite_differences() {
    let net = Network::new(&tiny_config(), 5).unwrap();
    // No RPN proposals: the ROI head trains on the ground-truth boxes alone, so the loss is a
    // smooth function of every weight (proposal selection would make it jump).
    let cfg = TrainConfig {
        train_pre_nms: 0,
        ..tiny_train(1)
    };
    let sample = toy().scene(7).0;
    let loss_at = || {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (l, _) = scene_loss(&net, &sample, &[], &cfg, &mut rng).unwrap();
        l
    };
    let grads = loss_at().backward().unwrap();
    // Per tensor, the element with the largest gradient: far above the f32 noise of the quotient.
    let probes = [
        "roi_head.cls_score.weight",
        "roi_head.fc7.weight",
        "roi_head.fc6.weight",
        "roi_head.reduce.weight",
        "rpn.conv.weight",
        "fusion.weight",
        "sketch.proj.weight",
        "sketch.conv2.lin.weight",
        "sketch.conv0.lin.weight",
        "layer2.0.downsample.0.weight",
        "bn1.weight",
        "conv1.weight",
    ];
    let mut bad = 0;
    for name in probes {
        let var = &net.params.vars[name];
        let g: Vec<f32> = grads
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let index = (0..g.len())
            .max_by(|&a, &b| g[a].abs().total_cmp(&g[b].abs()))
            .unwrap();
        let orig: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let eval = |delta: f32| {
            let mut p = orig.clone();
            p[index] += delta;
            var.set(&candle_core::Tensor::from_vec(p, var.dims(), var.device()).unwrap())
                .unwrap();
            loss_at().to_scalar::<f32>().unwrap() as f64
        };
        let h = 5e-3f32;
        let fd = (eval(h) - eval(-h)) / (2.0 * h as f64);
        eval(0.0);
        let an = g[index] as f64;
        // 20 %: ReLU and max kinks inside ±h blur single elements; a wrong backward (a 4× pool
        // gradient, a missing term, a sign) is far outside it.
        let tol = 0.2 * an.abs().max(fd.abs()) + 2e-4;
        eprintln!("{name}[{index}]: analytic {an}, numeric {fd}");
        // A zero gradient would make the comparison vacuous: every probe must carry signal.
        bad += usize::from((fd - an).abs() >= tol || an.abs() < 1e-5);
    }
    assert_eq!(bad, 0);
}

/// Two sketch classes a GCN separates easily: horizontal and vertical strokes, jittered.
struct LineSketches;

impl DataSource for LineSketches {
    fn sample(&mut self, _iteration: u64) -> sketchgrasp_train::error::Result<Sample> {
        unreachable!("pretraining only asks for sketches")
    }

    fn sketch_batch(
        &self,
        rng: &mut rand_chacha::ChaCha8Rng,
        per_class: usize,
    ) -> sketchgrasp_train::error::Result<Option<Vec<(sketchgrasp_train::graph::SketchGraph, u32)>>>
    {
        use rand::Rng;
        let mut out = Vec::new();
        for class in 0..2u32 {
            for _ in 0..per_class {
                let off: f32 = rng.random_range(0.1..0.9);
                let nodes: Vec<[f32; 2]> = (0..6)
                    .map(|i| {
                        let t = i as f32 / 5.0;
                        if class == 0 {
                            [t, off]
                        } else {
                            [off, t]
                        }
                    })
                    .collect();
                out.push((chain(nodes)?, class));
            }
        }
        Ok(Some(out))
    }
}

/// Runs `stage` on a fresh tiny network (seed 4), checks that it changed only the sketch
/// encoder's weights (`what` names the stage in a failure), and returns the network.
fn only_the_sketch_encoder_changes(what: &str, stage: impl FnOnce(&Network)) -> Network {
    let net = Network::new(&tiny_config(), 4).unwrap();
    let before = snapshot(&net);
    stage(&net);
    assert_only_the_sketch_encoder_changed(&before, &net, what);
    net
}

/// Sketch pretraining on [`LineSketches`], 8 per class; the last batch's (loss, accuracy).
fn pretrain_lines(
    net: &Network,
    cfg: &TrainConfig,
    on_step: &mut dyn FnMut(u64, f32, f32),
) -> (f32, f32) {
    pretrain::pretrain_sketch(net, &LineSketches, cfg, 8, on_step)
        .unwrap()
        .expect("labelled sketches")
}

#[test]
fn sketch_pretraining_with_a_cosine_margin_separates_the_classes_too() {
    let net = Network::new(&tiny_config(), 4).unwrap();
    let cfg = TrainConfig {
        sketch_pretrain_steps: 60,
        sketch_pretrain_margin: 0.35,
        ..tiny_train(0)
    };
    let mut losses = Vec::new();
    let last = pretrain_lines(&net, &cfg, &mut |_, loss, _| losses.push(loss));
    assert_eq!(last.1, 1.0, "final batch accuracy; losses {losses:?}");
    assert!(losses.iter().all(|l| l.is_finite()));
    assert!(losses[59] < losses[0], "{losses:?}");
}

#[test]
fn sketch_pretraining_separates_classes_and_touches_only_the_sketch_encoder() {
    let cfg = TrainConfig {
        sketch_pretrain_steps: 60,
        ..tiny_train(0)
    };
    let net = only_the_sketch_encoder_changes("sketch pretraining", |net| {
        let mut accuracies = Vec::new();
        let last = pretrain_lines(net, &cfg, &mut |_, _, acc| accuracies.push(acc));
        assert_eq!(accuracies.len(), 60);
        assert_eq!(last.1, 1.0, "final batch accuracy {accuracies:?}");
    });
    assert!(
        pretrain::pretrain_sketch(&net, &toy(), &cfg, 8, &mut |_, _, _| {})
            .unwrap()
            .is_none(),
        "the toy world has no labelled sketches"
    );
}

fn written_dataset(width: u32, height: u32) -> tempfile::TempDir {
    use sketchgrasp_world::dataset::{write_dataset, DatasetConfig};
    let dir = tempfile::tempdir().unwrap();
    let cfg = DatasetConfig {
        scenes: 6,
        seed: 11,
        scene: sketchgrasp_world::SceneConfig::with_size(width, height),
        test_fraction: 0.34,
        sketches: [12, 3, 3],
    };
    write_dataset(dir.path(), &cfg, |_| {}).unwrap();
    dir
}

#[test]
fn trains_from_a_dataset_directory_written_by_world_generate() {
    use sketchgrasp_train::dataset_data::DatasetSource;
    use sketchgrasp_world::SketchSplit;
    let data = written_dataset(96, 64);
    let config = tiny_config();
    let mut source = DatasetSource::open(data.path(), 0, Some(10), &config.sketch, 96, 64).unwrap();
    assert_eq!(source.num_images(), 4, "6 scenes, 2 of them test");
    let sample = source.sample(0).unwrap();
    assert_eq!((sample.width, sample.height), (96, 64));
    assert!(!sample.queries.is_empty());
    assert!(sample.queries.iter().all(|q| !q.grasps.is_empty()));
    // Few-shot: at most 10 sketches per category reach pretraining batches.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let batch = source.sketch_batch(&mut rng, 3).unwrap().unwrap();
    assert!(!batch.is_empty() && batch.len() % 3 == 0);

    let out = tempfile::tempdir().unwrap();
    let net = Network::new(&config, 2).unwrap();
    let last = trainer::train(
        &net,
        &mut source,
        &tiny_train(3),
        out.path(),
        false,
        &mut |_| {},
    )
    .unwrap()
    .unwrap();
    assert_eq!(last.iteration, 3);
    assert!(last.loss.total.is_finite());
    let r = sketchgrasp_train::world_eval::evaluate_dataset(&net, data.path(), SketchSplit::TestA)
        .unwrap();
    assert_eq!(r.scenes, 2);
    assert!(r.metrics.queries > 0);
}

#[test]
fn a_dataset_of_another_image_size_is_refused_by_name() {
    use sketchgrasp_train::dataset_data::DatasetSource;
    let data = written_dataset(64, 48);
    let config = tiny_config();
    let mut source = DatasetSource::open(data.path(), 0, None, &config.sketch, 96, 64).unwrap();
    let err = source.sample(0).unwrap_err().to_string();
    assert!(err.contains("64×48") && err.contains("96×64"), "{err}");
    let missing = DatasetSource::open(&data.path().join("nope"), 0, None, &config.sketch, 96, 64);
    assert!(missing.is_err());
}

#[test]
fn other_objects_grasps_join_the_roi_batch_as_background() {
    let net = Network::new(&tiny_config(), 5).unwrap();
    let sample = (0..50)
        .map(|s| toy().scene(s).0)
        .find(|s| s.queries.len() >= 2)
        .expect("a toy scene with two queries");
    // No proposals: the ROI batch is the ground truth alone, plus the hard negatives when on.
    let loss = |other_negatives: bool| {
        let cfg = TrainConfig {
            train_pre_nms: 0,
            queries_per_image: 1,
            roi_other_negatives: other_negatives,
            ..tiny_train(1)
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        scene_loss(&net, &sample, &[], &cfg, &mut rng).unwrap().1
    };
    let (off, on) = (loss(false), loss(true));
    assert!(on.roi_cls.is_finite() && off.roi_cls.is_finite());
    // Same RPN, a different ROI classification batch.
    assert_eq!(on.rpn_cls, off.rpn_cls);
    assert_ne!(on.roi_cls, off.roi_cls);
}

#[test]
fn the_auxiliary_segmentation_head_learns_and_stays_out_of_the_model_files() {
    use sketchgrasp_train::world_data::WorldSource;
    let config = tiny_config();
    let mut source = WorldSource::new(
        sketchgrasp_world::SceneConfig::with_size(96, 64),
        4,
        None,
        &config.sketch,
    );
    // Labels: one per pixel, a category exactly where the world's mask shows an object.
    let (scene, sample, _) = source
        .eval_scene(sketchgrasp_world::SketchSplit::TestA, 0)
        .unwrap();
    assert_eq!(sample.labels.len(), 96 * 64);
    for (o, (&l, &m)) in sample.labels.iter().zip(&scene.instance_mask).enumerate() {
        assert_eq!(l == 0, m == 0, "pixel {o}");
        if m > 0 {
            let c = scene.instances[m as usize - 1].category;
            assert_eq!(l as usize, 1 + c.index());
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let net = Network::new(&config, 2).unwrap();
    let cfg = TrainConfig {
        aux_seg_weight: 1.0,
        ..tiny_train(40)
    };
    let mut aux = Vec::new();
    trainer::train(&net, &mut source, &cfg, dir.path(), false, &mut |r| {
        aux.push(r.loss.aux_seg)
    })
    .unwrap();
    assert!(aux.iter().all(|l| l.is_finite() && *l > 0.0));
    let mean = |s: &[f32]| s.iter().sum::<f32>() / s.len() as f32;
    assert!(
        mean(&aux[30..]) < 0.8 * mean(&aux[..10]),
        "aux loss {} -> {}",
        mean(&aux[..10]),
        mean(&aux[30..])
    );
    // The head is in the checkpoint (to resume) but not in the runtime's weights.
    let ck = candle_core::safetensors::load(dir.path().join(trainer::CHECKPOINT_FILE), &net.device)
        .unwrap();
    assert!(ck.contains_key("aux_seg.weight") && ck.contains_key("momentum.aux_seg.weight"));
    let model =
        candle_core::safetensors::load(dir.path().join("model.safetensors"), &net.device).unwrap();
    assert!(!model.keys().any(|k| k.starts_with("aux_seg")));
    trainer::load_model(dir.path()).unwrap();
}

#[test]
fn a_stride_16_model_initialises_a_stride_8_run() {
    let dir = tempfile::tempdir().unwrap();
    let s16 = Network::new(&tiny_config(), 4).unwrap();
    trainer::export_model(&s16, dir.path()).unwrap();
    let mut cfg8 = tiny_config();
    cfg8.trunk.output_stride = 8;
    let s8 = Network::new(&cfg8, 9).unwrap();
    trainer::init_from(&s8, dir.path()).unwrap();
    let (a, b) = (s16.params.export(), s8.params.export());
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, t) in &a {
        assert_eq!(max_abs_diff(t, &b[name]), 0.0, "{name}");
    }
    // The stride-8 run trains on a map twice as fine.
    let mut source = toy();
    let sample = source.sample(0).unwrap();
    let x = s8.image_tensor(&sample.rgb, 64, 96).unwrap();
    assert_eq!(s8.trunk(&x, false).unwrap().dims()[2..], [8, 12]);
    assert_eq!(s16.trunk(&x, false).unwrap().dims()[2..], [4, 6]);
    // Weights of another width are refused, naming the tensor.
    let mut wide = tiny_config();
    wide.trunk.base_width = 16;
    let other = Network::new(&wide, 1).unwrap();
    let err = trainer::init_from(&other, dir.path())
        .unwrap_err()
        .to_string();
    assert!(err.contains("shape"), "{err}");
    let err = trainer::init_from(&s8, &dir.path().join("missing"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.safetensors"), "{err}");
}

/// Eight classes of straight lines at angles k·22.5°: the "generated" sketches are the bare
/// lines, the "human" ones the same lines shorter or longer, shifted, shaky and with a hook at
/// one end, so a random encoder does not already put them by their class's generated ones.
struct AngledLines;

impl AngledLines {
    fn line(
        rng: &mut rand_chacha::ChaCha8Rng,
        class: u32,
        human: bool,
    ) -> sketchgrasp_train::graph::SketchGraph {
        use rand::Rng;
        let a = class as f32 * std::f32::consts::PI / 8.0;
        let (dx, dy) = (a.cos(), a.sin());
        let (len, shift, shake) = if human {
            (
                rng.random_range(0.5..1.0f32),
                rng.random_range(-0.15..0.15f32),
                0.03f32,
            )
        } else {
            (0.9, 0.0, 0.0)
        };
        let mut nodes: Vec<[f32; 2]> = (0..8)
            .map(|i| {
                let t = (i as f32 / 7.0 - 0.5) * len;
                let j = |rng: &mut rand_chacha::ChaCha8Rng| rng.random_range(-1.0..=1.0f32) * shake;
                [0.5 + shift + t * dx + j(rng), 0.5 + shift + t * dy + j(rng)]
            })
            .collect();
        if human {
            let end = nodes[7];
            nodes.push([end[0] - 0.2 * dy, end[1] + 0.2 * dx]);
        }
        chain(nodes).unwrap()
    }

    fn batch(
        rng: &mut rand_chacha::ChaCha8Rng,
        per_class: usize,
        human: bool,
    ) -> Vec<(sketchgrasp_train::graph::SketchGraph, u32)> {
        (0..8u32)
            .flat_map(|k| (0..per_class).map(move |_| k))
            .map(|k| (Self::line(rng, k, human), k))
            .collect()
    }
}

type Labelled =
    sketchgrasp_train::error::Result<Option<Vec<(sketchgrasp_train::graph::SketchGraph, u32)>>>;

impl DataSource for AngledLines {
    fn sample(&mut self, _iteration: u64) -> sketchgrasp_train::error::Result<Sample> {
        Err(TrainError::Data("sketches only".into()))
    }
    fn human_sketches(&self, rng: &mut rand_chacha::ChaCha8Rng, per_class: usize) -> Labelled {
        Ok(Some(Self::batch(rng, per_class, true)))
    }
    fn generated_sketches(
        &self,
        rng: &mut rand_chacha::ChaCha8Rng,
        per_class: usize,
        _augment: bool,
    ) -> Labelled {
        Ok(Some(Self::batch(rng, per_class, false)))
    }
    fn validation_sketches(&self) -> Labelled {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(77);
        Ok(Some(Self::batch(&mut rng, 6, true)))
    }
}

#[test]
fn distillation_puts_human_sketches_by_their_category_and_touches_only_the_sketch_encoder() {
    use sketchgrasp_train::distill::{distill_sketch, DistillSettings, Teacher};
    let cfg = TrainConfig {
        lr: 0.1,
        ..tiny_train(0)
    };
    only_the_sketch_encoder_changes("the distillation", |net| {
        // The frozen copy is the same seeded network: the CLI's teacher, loaded apart.
        let frozen = Network::new(&tiny_config(), 4).unwrap();
        let teacher = Teacher::capture(net, &AngledLines, 1)
            .unwrap()
            .with_frozen(frozen);
        let mut reports = Vec::new();
        let settings = DistillSettings {
            steps: 200,
            per_class: 4,
            keep: 4.0,
        };
        let last = distill_sketch(net, &teacher, &AngledLines, &cfg, settings, &mut |r| {
            reports.push(*r)
        })
        .unwrap()
        .expect("held-out human sketches");
        let first = reports[0];
        assert_eq!((first.step, last.step), (0, 200));
        assert_eq!(
            first.generated_drift, 0.0,
            "the teacher is the encoder as loaded"
        );
        assert!(
            last.human_accuracy > first.human_accuracy + 0.25,
            "held-out human accuracy {} → {}",
            first.human_accuracy,
            last.human_accuracy
        );
        assert!(
            last.generated_drift.is_finite() && last.generated_drift < 0.5,
            "{last:?}"
        );
    });
}
