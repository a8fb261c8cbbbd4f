//! The paper's image variant of the sketch encoder (`sketch.kind = "image"`) runs through the
//! whole network: it loads from a model directory, its Fs is the image encoder's own, and grasps
//! come out.

use sketchgrasp_detector::network::SketchEncoder;
use sketchgrasp_detector::Network;
use sketchgrasp_model::config::{ModelConfig, SketchEncoderKind, TrunkConfig};
use sketchgrasp_sketch::{preprocess, ImageSketchEncoder, PreprocessConfig, Sketch, Stroke};

fn image_variant() -> ModelConfig {
    let mut cfg = ModelConfig::paper();
    cfg.trunk = TrunkConfig::resnet18(4);
    cfg.sketch.kind = SketchEncoderKind::Image;
    cfg.sketch.raster_size = 64;
    cfg.sketch.raster_trunk = Some(TrunkConfig::resnet18(4));
    cfg.rpn.mid_channels = 8;
    cfg.roi_head.reduce_channels = 4;
    cfg.roi_head.fc_width = 16;
    cfg
}

fn triangle() -> Sketch {
    Sketch::new(vec![Stroke::new(vec![
        [10.0, 200.0],
        [128.0, 20.0],
        [240.0, 200.0],
        [10.0, 200.0],
    ])])
}

#[test]
fn the_image_sketch_encoder_runs_end_to_end_from_a_model_directory() {
    let cfg = image_variant();
    let tensors = Network::random_tensors(&cfg, 7).unwrap();
    assert!(tensors.iter().any(|t| t.name.starts_with("sketch_cnn.")));
    assert!(!tensors.iter().any(|t| t.name.starts_with("sketch.conv")));
    let dir = tempfile::tempdir().unwrap();
    Network::save_dir(dir.path(), &cfg, &tensors).unwrap();
    let net = Network::load(dir.path()).unwrap();
    assert!(matches!(net.sketch_encoder(), SketchEncoder::Image(_)));

    let fs = net.encode_sketch(&triangle()).unwrap();
    assert_eq!(fs.len(), cfg.feature_channels());
    // The same weights through the sketch crate's encoder directly (and its naive reference).
    let direct =
        ImageSketchEncoder::random(&cfg.sketch, cfg.feature_channels(), 7 ^ 0x5eed_0001).unwrap();
    let graph = preprocess(&triangle(), &PreprocessConfig::from(&cfg.sketch)).unwrap();
    assert_eq!(fs, direct.encode(&graph).unwrap());
    let reference = direct.encode_reference(&graph).unwrap();
    for (a, b) in fs.iter().zip(&reference) {
        assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
    }

    let (w, h) = (64usize, 48usize);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
    let fc = net.encode_image(&rgb, w, h).unwrap();
    let query = net.fold_query(&fs).unwrap();
    let grasps = net.detect(fc.view(), &query, 5).unwrap();
    assert!(grasps.len() <= 5);
}

#[test]
fn an_image_variant_without_its_raster_trunk_is_a_config_error() {
    let mut cfg = image_variant();
    cfg.sketch.raster_trunk = None;
    let err = Network::random(&cfg, 1).unwrap_err();
    assert!(err.to_string().contains("raster_trunk"), "{err}");
}
