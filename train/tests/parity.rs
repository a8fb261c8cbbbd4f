//! The candle network and the faer runtime (`sketchgrasp-detector`) on the same weights and inputs
//! agree on Fc, Fs, the RPN outputs and the final grasps, within 1e-4 relative, with either sketch
//! encoder (the GCN, or the image variant: rasterised sketch through its own trunk).

mod common;

use candle_core::Tensor;
use common::small_detector;
use sketchgrasp_model::config::{
    BatchNormStats, ModelConfig, RoiDecode, SketchEncoderKind, TrunkConfig,
};
use sketchgrasp_sketch::{preprocess, PreprocessConfig, Sketch, Stroke};
use sketchgrasp_train::net::Network;
use sketchgrasp_train::{infer, trainer, world_data};
use sketchgrasp_world::{generate_sketch, Category, Scene, SceneConfig, SketchSplit};
use std::collections::BTreeMap;

/// 128 × 96, anchors 0.5, 1, 2 × ratios 0.5, 1, 300 / 60 proposals, a GCN of hidden width 16.
fn small_config() -> ModelConfig {
    let mut c = small_detector((128, 96), &[0.5, 1.0, 2.0], &[0.5, 1.0], (300, 60));
    c.sketch.hidden = 16;
    c
}

/// Seeded random weights with non-trivial BatchNorm (random γ, β and running statistics), so
/// every residual branch and every fold is exercised.
fn randomised(net: &Network, head_scale: f32) {
    let mut state = 12345u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
    };
    let mut out = BTreeMap::new();
    for (name, t) in net.params.export() {
        let n = t.elem_count();
        let bn = name.contains("bn") || name.contains("downsample.1");
        let v: Vec<f32> = if name.ends_with("running_var") {
            (0..n).map(|_| 0.5 + next().abs() * 2.0).collect()
        } else if bn || name.ends_with("running_mean") {
            (0..n)
                .map(|_| 0.2 * next() + if name.ends_with(".weight") { 1.0 } else { 0.0 })
                .collect()
        } else if name.starts_with("rpn.") || name.starts_with("roi_head.") {
            // The default head init (std 0.01) leaves scores nearly tied; spread them (less on
            // a per-image normalised Fc, whose larger values would saturate the head).
            let t: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
            t.iter().map(|x| x * head_scale + 0.05 * next()).collect()
        } else {
            t.flatten_all().unwrap().to_vec1().unwrap()
        };
        out.insert(name, Tensor::from_vec(v, t.dims(), &net.device).unwrap());
    }
    net.params.import(&out, "randomised").unwrap();
}

fn max_rel(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
        / scale
}

#[test]
fn candle_and_runtime_agree() {
    agree(RoiDecode::PerClass);
}

#[test]
fn candle_and_runtime_agree_with_the_best_class_decode() {
    agree(RoiDecode::BestClass);
}

#[test]
fn candle_and_runtime_agree_at_stride_8() {
    agree_on(RoiDecode::BestClass, 8);
}

#[test]
fn candle_and_runtime_agree_at_stride_4() {
    agree_on(RoiDecode::BestClass, 4);
}

#[test]
fn candle_and_runtime_agree_with_each_images_batch_norm_statistics() {
    agree_with(RoiDecode::BestClass, 8, BatchNormStats::Image);
}

fn agree(decode: RoiDecode) {
    agree_on(decode, 16);
}

fn agree_on(decode: RoiDecode, output_stride: usize) {
    agree_with(decode, output_stride, BatchNormStats::Running);
}

fn agree_with(decode: RoiDecode, output_stride: usize, batch_norm: BatchNormStats) {
    let mut cfg = small_config();
    cfg.roi_head.decode = decode;
    cfg.trunk.output_stride = output_stride;
    cfg.trunk.batch_norm = batch_norm;
    let head_scale = match batch_norm {
        BatchNormStats::Running => 10.0,
        BatchNormStats::Image => 1.0,
    };
    agree_on_config(&cfg, head_scale, &[(Category::Mouse, 3)]);
}

/// The image sketch encoder: a small raster trunk (basic [1, 1, 1], width 16, 64-pixel rasters).
fn image_sketch_config(raster_batch_norm: BatchNormStats) -> ModelConfig {
    let mut cfg = small_config();
    cfg.roi_head.decode = RoiDecode::BestClass;
    cfg.trunk.output_stride = 8;
    cfg.sketch.kind = SketchEncoderKind::Image;
    cfg.sketch.raster_size = 64;
    cfg.sketch.raster_trunk = Some(TrunkConfig {
        layers: [1, 1, 1],
        batch_norm: raster_batch_norm,
        ..TrunkConfig::resnet18(16)
    });
    cfg
}

/// The image variant's Fs is signed and larger than the GCN's (no ReLU after `sketch_cnn.proj`):
/// the head's spread of 10 would saturate the scores into ties, so these tests spread it by 1.
const FEW_SKETCHES: [(Category, u64); 3] = [
    (Category::Mouse, 3),
    (Category::Banana, 1),
    (Category::Knife, 4),
];

#[test]
fn candle_and_runtime_agree_with_the_image_sketch_encoder() {
    agree_on_config(
        &image_sketch_config(BatchNormStats::Running),
        1.0,
        &FEW_SKETCHES,
    );
}

#[test]
fn candle_and_runtime_agree_with_the_image_sketch_encoder_at_each_rasters_statistics() {
    agree_on_config(
        &image_sketch_config(BatchNormStats::Image),
        1.0,
        &FEW_SKETCHES,
    );
}

#[test]
fn an_image_sketch_model_holds_the_runtimes_tensors_only() {
    let cfg = image_sketch_config(BatchNormStats::Running);
    let net = Network::new(&cfg, 7).unwrap();
    let names: Vec<String> = net.params.export().into_keys().collect();
    assert!(names
        .iter()
        .any(|n| n == "sketch_cnn.layer3.0.downsample.0.weight"));
    assert!(names.iter().any(|n| n == "sketch_cnn.proj.bias"));
    assert!(!names.iter().any(|n| n.starts_with("sketch.")), "{names:?}");
    assert!(net
        .sketch_vars()
        .keys()
        .all(|n| n.starts_with("sketch_cnn.")));
    // A raster side the runtime refuses is refused here, by name.
    let mut bad = cfg.clone();
    bad.sketch.raster_size = 72;
    let err = Network::new(&bad, 7).err().expect("raster_size 72 refused");
    assert!(err.to_string().contains("raster_size 72"), "{err}");
    bad.sketch.raster_size = 64;
    bad.sketch.raster_trunk = None;
    let err = Network::new(&bad, 7)
        .err()
        .expect("no raster trunk refused");
    assert!(err.to_string().contains("raster_trunk"), "{err}");
}

/// Exports `cfg` with randomised weights, loads it in the runtime, and compares Fc, Fs (the
/// candle side as one batch of all `sketches`), the RPN and the grasps for each sketch.
fn agree_on_config(cfg: &ModelConfig, head_scale: f32, sketches: &[(Category, u64)]) {
    let net = Network::new(cfg, 7).unwrap();
    randomised(&net, head_scale);
    let dir = tempfile::tempdir().unwrap();
    trainer::export_model(&net, dir.path()).unwrap();
    let runtime = sketchgrasp_detector::Network::load(dir.path()).unwrap();
    let scene = Scene::generate(&SceneConfig::with_size(128, 96), 5).unwrap();
    let pre = PreprocessConfig::from(&cfg.sketch);
    let graphs: Vec<_> = sketches
        .iter()
        .map(|&(c, i)| world_data::sketch_graph(c, SketchSplit::TestA, i, &pre).unwrap())
        .collect();
    let batch = net
        .sketch(&graphs.iter().collect::<Vec<_>>(), false)
        .unwrap();
    for (k, (&(category, index), graph)) in sketches.iter().zip(&graphs).enumerate() {
        let strokes = generate_sketch(category, SketchSplit::TestA, index);
        let sketch = Sketch::new(strokes.into_iter().map(Stroke::new).collect());
        let fs = runtime
            .encode_graph(&preprocess(&sketch, &pre).unwrap())
            .unwrap();
        let batched: Vec<f32> = batch.get(k).unwrap().to_vec1().unwrap();
        let e = max_rel(&fs, &batched);
        assert!(
            e < 1e-4,
            "Fs of {category:?} #{index} in a batch differs: {e}"
        );
        agree_on_scene(cfg, &net, &runtime, &scene, graph, &fs);
    }
}

fn agree_on_scene(
    cfg: &ModelConfig,
    net: &Network,
    runtime: &sketchgrasp_detector::Network,
    scene: &Scene,
    graph: &sketchgrasp_train::graph::SketchGraph,
    fs: &[f32],
) {
    let output_stride = cfg.trunk.output_stride;
    let rgb: Vec<f32> = scene.rgb.iter().map(|&v| v as f32 / 255.0).collect();
    let ours = infer::detect(net, &rgb, 128, 96, graph).unwrap();
    let fc = runtime.encode_image(&scene.rgb, 128, 96).unwrap();
    let q = runtime.fold_query(fs).unwrap();
    let det = runtime.detect_staged(fc.view(), &q, 100).unwrap();

    // Fc: ours is [C, h, w], the runtime's NHWC [h, w, C].
    let (fh, fw) = ours.feature_size;
    assert_eq!((fh, fw), (96 / output_stride, 128 / output_stride));
    let c = cfg.feature_channels();
    let mut ours_nhwc = vec![0.0; ours.fc.len()];
    for ch in 0..c {
        for p in 0..fh * fw {
            ours_nhwc[p * c + ch] = ours.fc[ch * fh * fw + p];
        }
    }
    let e = max_rel(fc.data(), &ours_nhwc);
    assert!(e < 1e-4, "Fc differs: {e}");
    let e = max_rel(fs, &ours.fs);
    assert!(e < 1e-4, "Fs differs: {e}");
    // RPN: ours anchor-major [A·hw] and [A·hw, 4]; the runtime's cell-major [hw, A], [hw, 4A].
    let a = cfg.rpn.num_anchors();
    let hw = fh * fw;
    let mut logits = vec![0.0; a * hw];
    let mut deltas = vec![0.0; a * hw * 4];
    for an in 0..a {
        for p in 0..hw {
            logits[p * a + an] = ours.rpn_logits[an * hw + p];
            for d in 0..4 {
                deltas[p * 4 * a + 4 * an + d] = ours.rpn_deltas[(an * hw + p) * 4 + d];
            }
        }
    }
    let e = max_rel(&det.rpn.objectness, &logits);
    assert!(e < 1e-4, "RPN logits differ: {e}");
    let e = max_rel(&det.rpn.deltas, &deltas);
    assert!(e < 1e-4, "RPN deltas differ: {e}");
    // Final grasps: same count, same boxes, angles and scores in the same order.
    assert!(
        !ours.grasps.is_empty(),
        "the random network found no grasp: a vacuous test"
    );
    assert_eq!(ours.grasps.len(), det.grasps.len());
    for (g, r) in ours.grasps.iter().zip(&det.grasps) {
        assert_eq!(g.theta_deg, r.theta_deg, "{g:?} vs {r:?}");
        for (x, y) in [(g.x, r.x), (g.y, r.y), (g.w, r.w), (g.h, r.h)] {
            assert!((x - y).abs() <= 1e-4 * 128.0, "{g:?} vs {r:?}");
        }
        assert!((g.score - r.score).abs() <= 1e-4, "{g:?} vs {r:?}");
    }
}
