//! Training with the image sketch encoder (rasterised sketch → its own ResNet trunk → mean pool →
//! linear): a few steps on the toy world train every part of it with finite losses, the exported
//! model loads back to the same outputs, and a batch of rasters encodes as each one alone. Parity
//! with the runtime is in `parity.rs`.

mod common;

use common::{chain, toy, toy_detector};
use sketchgrasp_model::config::{ModelConfig, SketchEncoderKind, TrunkConfig};
use sketchgrasp_train::data::Augment;
use sketchgrasp_train::graph::SketchGraph;
use sketchgrasp_train::net::Network;
use sketchgrasp_train::{infer, trainer};

/// `train_loop.rs`'s tiny model with a small raster trunk (basic [1, 1, 1], width 16, 64 px).
fn tiny_image_config() -> ModelConfig {
    let mut c = toy_detector();
    c.sketch.kind = SketchEncoderKind::Image;
    c.sketch.raster_size = 64;
    c.sketch.raster_trunk = Some(TrunkConfig {
        layers: [1, 1, 1],
        ..TrunkConfig::resnet18(16)
    });
    c
}

fn line(from: [f32; 2], to: [f32; 2]) -> SketchGraph {
    let nodes: Vec<[f32; 2]> = (0..5)
        .map(|i| {
            let t = i as f32 / 4.0;
            [
                from[0] + t * (to[0] - from[0]),
                from[1] + t * (to[1] - from[1]),
            ]
        })
        .collect();
    chain(nodes).unwrap()
}

#[test]
fn an_image_sketch_model_trains_a_few_steps_and_exports() {
    let dir = tempfile::tempdir().unwrap();
    let net = Network::new(&tiny_image_config(), 1).unwrap();
    let values = |name: &str| -> Vec<f32> {
        net.params
            .var(name)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    let learned = [
        "sketch_cnn.conv1.weight",
        "sketch_cnn.layer3.0.conv2.weight",
        "sketch_cnn.proj.weight",
    ];
    let before: Vec<Vec<f32>> = learned.iter().map(|n| values(n)).collect();
    let cfg = trainer::TrainConfig {
        iterations: 6,
        lr: 0.01,
        warmup: 2,
        rpn_batch: 64,
        roi_batch: 64,
        train_pre_nms: 200,
        train_post_nms: 50,
        checkpoint_every: 6,
        augment: Augment {
            flip: 0.0,
            ..Augment::default()
        },
        ..trainer::TrainConfig::default()
    };
    let mut losses = Vec::new();
    trainer::train(&net, &mut toy(), &cfg, dir.path(), false, &mut |r| {
        losses.push(r.loss.total)
    })
    .unwrap();
    assert_eq!(losses.len(), 6);
    assert!(losses.iter().all(|l| l.is_finite()), "{losses:?}");
    // The whole sketch CNN learns: the stem, the deepest block's last conv, the projection.
    for (name, was) in learned.iter().zip(&before) {
        assert_ne!(&values(name), was, "{name} did not change in training");
    }
    let back = trainer::load_model(dir.path()).unwrap();
    let s = toy().scene(999).0;
    let g = &s.queries[0].graph;
    let a = infer::detect(&net, &s.rgb, 96, 64, g).unwrap();
    let b = infer::detect(&back, &s.rgb, 96, 64, g).unwrap();
    assert_eq!(a.fs, b.fs);
    assert_eq!(a.rpn_logits, b.rpn_logits);
}

#[test]
fn a_batch_of_rasters_encodes_as_each_alone_and_tells_drawings_apart() {
    let net = Network::new(&tiny_image_config(), 2).unwrap();
    let graphs = [
        line([0.0, 0.5], [1.0, 0.5]),
        line([0.5, 0.0], [0.5, 1.0]),
        line([0.0, 0.0], [1.0, 1.0]),
    ];
    let refs: Vec<&SketchGraph> = graphs.iter().collect();
    let batch: Vec<Vec<f32>> = net.sketch(&refs, false).unwrap().to_vec2().unwrap();
    assert_eq!(batch.len(), 3);
    assert_eq!(batch[0].len(), tiny_image_config().feature_channels());
    for (g, row) in graphs.iter().zip(&batch) {
        let alone: Vec<Vec<f32>> = net.sketch(&[g], false).unwrap().to_vec2().unwrap();
        for (x, y) in alone[0].iter().zip(row) {
            assert!((x - y).abs() <= 1e-5 * x.abs().max(1.0), "{x} vs {y}");
        }
    }
    assert_ne!(batch[0], batch[1]);
    assert!(
        net.sketch(&[], false).is_err(),
        "an empty batch is an error"
    );
}

#[test]
fn every_sketch_cnn_parameter_gets_a_gradient() {
    let net = Network::new(&tiny_image_config(), 3).unwrap();
    let graphs = [line([0.0, 0.2], [1.0, 0.7]), line([0.3, 0.0], [0.6, 1.0])];
    let refs: Vec<&SketchGraph> = graphs.iter().collect();
    // A loss that does not vanish at init (the zero-init last BN of each block makes many
    // gradients exactly zero for a plain sum).
    let fs = net.sketch(&refs, true).unwrap();
    let loss = fs.sqr().unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let vars = net.sketch_vars();
    assert!(vars.len() > 10, "{:?}", vars.keys());
    for (name, var) in &vars {
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("{name}: no gradient"));
        let norm: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
        // The branch convolutions before a zero-init BN get exactly zero at init; the rest not.
        let feeds_the_output = !(name.contains(".conv") || name.contains(".bn1."));
        assert!(
            norm.is_finite() && (norm > 0.0 || !feeds_the_output),
            "{name}: gradient norm {norm}"
        );
    }
}
