//! Trunk shapes, fast against reference on tiny inputs, loading from safetensors.

mod common;
use common::*;
use sketchgrasp_model::config::{BatchNormStats, TrunkConfig};
use sketchgrasp_model::ops::par_threads;
use sketchgrasp_model::{save_named, Nhwc, Tensor, Trunk, Weights, WeightsError};

#[test]
fn resnet50_has_1024_channels_at_stride_16() {
    let t = Trunk::random(&TrunkConfig::resnet50(), 1);
    let s = t.output_shape(Nhwc::new(1, 480, 640, 3)).unwrap();
    assert_eq!(s, Nhwc::new(1, 30, 40, 1024));
    let s = t.output_shape(Nhwc::new(1, 720, 1280, 3)).unwrap();
    assert_eq!(s, Nhwc::new(1, 45, 80, 1024));
    // 60.2 GMAC at 1280×720 (DESIGN §10) and 20.1 at 640×480.
    let g = t.macs(Nhwc::new(1, 720, 1280, 3)).unwrap() as f64 / 1e9;
    assert!((g - 60.2).abs() < 0.1, "{g}");
    let g = t.macs(Nhwc::new(1, 480, 640, 3)).unwrap() as f64 / 1e9;
    assert!((g - 20.1).abs() < 0.1, "{g}");
}

#[test]
fn resnet50_weights_use_torchvision_names() {
    let w = Trunk::random_weights(&TrunkConfig::resnet50(), 1);
    let names: Vec<&str> = w.iter().map(|t| t.name.as_str()).collect();
    for n in [
        "conv1.weight",
        "bn1.running_mean",
        "layer1.0.conv1.weight",
        "layer1.0.downsample.0.weight",
        "layer1.0.downsample.1.running_var",
        "layer3.5.conv3.weight",
        "layer3.5.bn3.bias",
    ] {
        assert!(names.contains(&n), "{n} missing");
    }
    assert!(!names.iter().any(|n| n.starts_with("layer4")));
    let params: usize = w
        .iter()
        .filter(|t| t.name.ends_with("weight") && t.shape.len() == 4)
        .map(|t| t.data.len())
        .sum();
    // torchvision ResNet-50 has 25,557,032 parameters: minus fc (2,049,000), BN affine (53,120) and
    // layer4's conv weights (14,942,208) leaves the conv weights through layer3.
    assert_eq!(params, 8_512_704);
}

#[test]
fn resnet18_width_multiplier_shapes() {
    let t = Trunk::random(&TrunkConfig::resnet18(16), 2);
    let s = t.output_shape(Nhwc::new(2, 64, 96, 3)).unwrap();
    assert_eq!(s, Nhwc::new(2, 4, 6, 64));
    let t = Trunk::random(&TrunkConfig::resnet34(8), 2);
    assert_eq!(
        t.output_shape(Nhwc::new(1, 33, 47, 3)).unwrap(),
        Nhwc::new(1, 3, 3, 32)
    );
    assert!(t.output_shape(Nhwc::new(1, 32, 32, 4)).is_err());
}

fn fast_matches_reference(config: TrunkConfig, shape: Nhwc, seed: u64) {
    let t = Trunk::random(&config, seed);
    let x = random_tensor(&mut rng(seed), shape);
    let r = t.forward_reference(x.view()).unwrap();
    for threads in [1, 2] {
        let f = t.forward(x.view(), par_threads(threads)).unwrap();
        assert_eq!(f.shape(), r.shape());
        let e = max_rel_err(f.data(), r.data());
        assert!(
            e < 1e-4,
            "{config:?} {shape} threads {threads}: rel err {e}"
        );
    }
    // Sane magnitudes from the random initialisation.
    let m = r.data().iter().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(m > 0.05 && m < 1e3, "max |out| = {m}");
}

/// A bottleneck trunk of base width 8 with running-statistics BatchNorm.
fn bottleneck(layers: [usize; 3], output_stride: usize) -> TrunkConfig {
    TrunkConfig {
        block: sketchgrasp_model::config::BlockKind::Bottleneck,
        layers,
        base_width: 8,
        output_stride,
        batch_norm: Default::default(),
    }
}

#[test]
fn resnet18_fast_matches_reference() {
    fast_matches_reference(TrunkConfig::resnet18(8), Nhwc::new(2, 40, 56, 3), 3);
}

#[test]
fn bottleneck_fast_matches_reference() {
    fast_matches_reference(bottleneck([2, 1, 2], 16), Nhwc::new(1, 35, 50, 3), 4);
}

#[test]
fn resnet50_fast_matches_reference_on_a_tiny_image() {
    fast_matches_reference(TrunkConfig::resnet50(), Nhwc::new(1, 32, 32, 3), 5);
}

#[test]
fn trunk_loads_from_a_file_with_prefix_and_reports_leftovers() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.safetensors");
    let config = TrunkConfig::resnet18(4);
    let mut tensors = Trunk::random_weights(&config, 9);
    for t in &mut tensors {
        t.name = format!("sketch_cnn.{}", t.name);
    }
    tensors.push(sketchgrasp_model::NamedTensor::new(
        "sketch_cnn.proj.bias",
        vec![2],
        vec![0.0; 2],
    ));
    save_named(&path, &tensors).unwrap();
    let mut w = Weights::load(&path).unwrap();
    let loaded = Trunk::new(&config, &mut w, "sketch_cnn.").unwrap();
    match w.finish() {
        Err(WeightsError::Unexpected { names, .. }) => {
            assert_eq!(names, vec!["sketch_cnn.proj.bias"])
        }
        other => panic!("expected leftovers, got {other:?}"),
    }
    let x = random_tensor(&mut rng(1), Nhwc::new(1, 32, 32, 3));
    let a = loaded.forward(x.view(), par_threads(1)).unwrap();
    let b = Trunk::random(&config, 9)
        .forward(x.view(), par_threads(1))
        .unwrap();
    assert_eq!(a.data(), b.data());
    // A wrong architecture names the first tensor that does not fit.
    let mut w = Weights::load(&path).unwrap();
    let err = Trunk::new(&TrunkConfig::resnet18(8), &mut w, "sketch_cnn.").unwrap_err();
    assert!(err.to_string().contains("sketch_cnn.conv1.weight"), "{err}");
}

#[test]
fn stride_8_dilates_layer3_and_keeps_the_weights() {
    let s16 = TrunkConfig::resnet18(8);
    let s8 = TrunkConfig {
        output_stride: 8,
        ..s16.clone()
    };
    let names = |c: &TrunkConfig| -> Vec<(String, Vec<usize>)> {
        Trunk::random_weights(c, 1)
            .into_iter()
            .map(|t| (t.name, t.shape))
            .collect()
    };
    assert_eq!(names(&s8), names(&s16));
    let t = Trunk::random(&s8, 1);
    assert_eq!(
        t.output_shape(Nhwc::new(1, 240, 320, 3)).unwrap(),
        Nhwc::new(1, 30, 40, 32)
    );
    let g = |li, bi| s8.block_geometry(li, bi);
    assert_eq!((g(1, 0).stride, g(1, 0).later_dilation), (2, 1));
    assert_eq!(
        (
            g(2, 0).stride,
            g(2, 0).first_dilation,
            g(2, 0).later_dilation
        ),
        (1, 1, 2)
    );
    assert_eq!((g(2, 1).stride, g(2, 1).first_dilation), (1, 2));
    fast_matches_reference(s8, Nhwc::new(1, 48, 64, 3), 5);
    fast_matches_reference(bottleneck([1, 1, 2], 8), Nhwc::new(1, 35, 50, 3), 6);
}

#[test]
fn stride_4_dilates_layer2_by_2_and_layer3_by_4() {
    let s4 = TrunkConfig {
        output_stride: 4,
        ..TrunkConfig::resnet18(8)
    };
    let t = Trunk::random(&s4, 1);
    assert_eq!(
        t.output_shape(Nhwc::new(1, 240, 320, 3)).unwrap(),
        Nhwc::new(1, 60, 80, 32)
    );
    let g = |li, bi| {
        let g = s4.block_geometry(li, bi);
        (g.stride, g.first_dilation, g.later_dilation)
    };
    assert_eq!(g(0, 0), (1, 1, 1));
    assert_eq!(g(1, 0), (1, 1, 2));
    assert_eq!(g(1, 1), (1, 2, 2));
    assert_eq!(g(2, 0), (1, 2, 4));
    assert_eq!(g(2, 1), (1, 4, 4));
    fast_matches_reference(s4, Nhwc::new(1, 48, 64, 3), 7);
}

fn image_stats(config: TrunkConfig) -> TrunkConfig {
    TrunkConfig {
        batch_norm: BatchNormStats::Image,
        ..config
    }
}

#[test]
fn image_statistics_batch_norm_fast_matches_reference() {
    let s8 = TrunkConfig {
        output_stride: 8,
        ..TrunkConfig::resnet18(8)
    };
    fast_matches_reference(image_stats(s8), Nhwc::new(2, 48, 64, 3), 7);
    fast_matches_reference(
        image_stats(bottleneck([1, 1, 2], 16)),
        Nhwc::new(1, 35, 50, 3),
        8,
    );
}

#[test]
fn image_statistics_make_each_image_its_own_reference() {
    let cfg = image_stats(TrunkConfig::resnet18(8));
    let t = Trunk::random(&cfg, 3);
    let x = random_tensor(&mut rng(3), Nhwc::new(1, 48, 64, 3));
    let y = t.forward(x.view(), par_threads(1)).unwrap();
    // The convolutions have no bias, so a brighter-contrast image (the input scaled) normalises
    // to the same features; with the running statistics it does not.
    let mut x3 = x.clone();
    x3.data_mut().iter_mut().for_each(|v| *v *= 3.0);
    let y3 = t.forward(x3.view(), par_threads(1)).unwrap();
    assert!(max_rel_err(y3.data(), y.data()) < 1e-4);
    let running = Trunk::random(&TrunkConfig::resnet18(8), 3);
    let (r, r3) = (
        running.forward(x.view(), par_threads(1)).unwrap(),
        running.forward(x3.view(), par_threads(1)).unwrap(),
    );
    assert!(max_rel_err(r3.data(), r.data()) > 0.1);
    assert!(max_rel_err(r.data(), y.data()) > 0.1, "the two modes agree");
    // In a batch, each image is normalised alone.
    let other = random_tensor(&mut rng(4), Nhwc::new(1, 48, 64, 3));
    let mut both = x.data().to_vec();
    both.extend(other.data().iter().map(|v| 5.0 * v - 1.0));
    let both = Tensor::from_vec(Nhwc::new(2, 48, 64, 3), both).unwrap();
    let yb = t.forward(both.view(), par_threads(2)).unwrap();
    let half = y.data().len();
    assert!(max_rel_err(&yb.data()[..half], y.data()) < 1e-4);
}

/// Winograd's rounding through the whole trunk, at the paper's camera size: the 3×3
/// convolutions by Winograd against the same trunk by im2col (itself tested against the naive
/// reference above).
#[test]
fn the_trunk_by_winograd_is_within_1e_4_of_im2col_at_1280x720() {
    use sketchgrasp_model::ops::ConvAlgo;
    let config = TrunkConfig::resnet50();
    let fast = Trunk::random(&config, 5);
    let plain = Trunk::random(&config, 5)
        .with_conv3x3(ConvAlgo::Im2col)
        .unwrap();
    let mut r = rng(6);
    let x = random_tensor(&mut r, Nhwc::new(1, 720, 1280, 3));
    let a = fast.forward(x.view(), par_threads(0)).unwrap();
    let b = plain.forward(x.view(), par_threads(0)).unwrap();
    let e = max_rel_err(a.data(), b.data());
    assert!(e <= 1e-4, "max rel err {e}");
}
