//! Bad input gets a clear typed error naming what was wrong, and model directories round-trip.

mod common;

use common::small_config;
use sketchgrasp_detector::{DetectorError, Network};
use sketchgrasp_model::config::{ModelConfig, TrunkConfig};
use sketchgrasp_model::{Nhwc, Tensor};

#[test]
fn images_of_the_wrong_size_or_channel_count_are_rejected() {
    let net = Network::random(&small_config(), 1).unwrap();
    let err = net
        .encode_image(&vec![0; 100 * 64 * 3], 100, 64)
        .unwrap_err();
    assert!(
        matches!(
            err,
            DetectorError::ImageSize {
                width: 100,
                height: 64
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("100×64"), "{err}");
    // An RGBA buffer for a 64×32 image: 4 bytes per pixel instead of 3.
    let err = net.encode_image(&vec![0; 64 * 32 * 4], 64, 32).unwrap_err();
    assert!(
        matches!(
            err,
            DetectorError::ImageBuffer {
                expected: 6144,
                got: 8192,
                ..
            }
        ),
        "{err}"
    );
    assert!(net.encode_image(&[], 0, 0).is_err());
    assert_eq!(
        net.encode_image(&vec![0; 64 * 32 * 3], 64, 32)
            .unwrap()
            .shape(),
        Nhwc::new(1, 2, 4, 16)
    );
}

#[test]
fn features_of_the_wrong_length_are_rejected() {
    let net = Network::random(&small_config(), 1).unwrap();
    let err = net.fold_query(&[0.0; 15]).unwrap_err();
    assert!(
        matches!(
            err,
            DetectorError::SketchFeatureLength {
                expected: 16,
                got: 15
            }
        ),
        "{err}"
    );
    let q = net.fold_query(&[0.1; 16]).unwrap();
    let fc = Tensor::zeros(Nhwc::new(1, 3, 4, 32));
    let err = net.detect(fc.view(), &q, 5).unwrap_err();
    assert!(
        matches!(err, DetectorError::ImageFeatureShape { channels: 16, .. }),
        "{err}"
    );
    // Two views only where the config asks for the mirrored one.
    let fc = Tensor::zeros(Nhwc::new(2, 3, 4, 16));
    assert!(!net.config().inference.mirror);
    let err = net.detect(fc.view(), &q, 5).unwrap_err();
    assert!(err.to_string().contains("inference.mirror"), "{err}");
    // A query folded by a network with another channel count.
    let mut other = small_config();
    other.trunk = TrunkConfig::resnet18(8);
    let q32 = Network::random(&other, 1)
        .unwrap()
        .fold_query(&[0.1; 32])
        .unwrap();
    let fc = Tensor::zeros(Nhwc::new(1, 3, 4, 16));
    let err = net.detect(fc.view(), &q32, 5).unwrap_err();
    assert!(
        matches!(
            err,
            DetectorError::QueryMismatch {
                query: 32,
                model: 16
            }
        ),
        "{err}"
    );
}

#[test]
fn model_directory_round_trips() {
    let cfg = small_config();
    let dir = tempfile::tempdir().unwrap();
    Network::save_dir(dir.path(), &cfg, &Network::random_tensors(&cfg, 9).unwrap()).unwrap();
    let loaded = Network::load(dir.path()).unwrap();
    let fresh = Network::random(&cfg, 9).unwrap();
    let rgb: Vec<u8> = (0..128 * 96 * 3).map(|i| (i % 256) as u8).collect();
    let fc = loaded.encode_image(&rgb, 128, 96).unwrap();
    assert_eq!(fc, fresh.encode_image(&rgb, 128, 96).unwrap());
    let q = loaded.fold_query(&[0.3; 16]).unwrap();
    let a = loaded.detect(fc.view(), &q, 10).unwrap();
    let b = fresh
        .detect(fc.view(), &fresh.fold_query(&[0.3; 16]).unwrap(), 10)
        .unwrap();
    assert_eq!(a, b);
}

#[test]
fn weights_that_do_not_match_the_config_name_the_tensor() {
    let cfg = small_config();
    let dir = tempfile::tempdir().unwrap();
    let tensors = Network::random_tensors(&cfg, 2).unwrap();

    // The config says M = 16 while the file was written for M = 8.
    let mut wider = cfg.clone();
    wider.rpn.mid_channels = 16;
    Network::save_dir(dir.path(), &wider, &tensors).unwrap();
    let err = Network::load(dir.path()).unwrap_err().to_string();
    assert!(
        err.contains("rpn.conv.weight") && err.contains("[16, 16, 3, 3]"),
        "{err}"
    );

    // A tensor missing.
    let missing: Vec<_> = tensors
        .iter()
        .filter(|t| t.name != "roi_head.fc7.bias")
        .cloned()
        .collect();
    Network::save_dir(dir.path(), &cfg, &missing).unwrap();
    let err = Network::load(dir.path()).unwrap_err().to_string();
    assert!(
        err.contains("roi_head.fc7.bias") && err.contains("missing"),
        "{err}"
    );

    // An extra tensor nobody takes.
    let mut extra = tensors.clone();
    extra.push(sketchgrasp_model::NamedTensor::new(
        "rpn.extra.weight",
        vec![2],
        vec![0.0; 2],
    ));
    Network::save_dir(dir.path(), &cfg, &extra).unwrap();
    let err = Network::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("rpn.extra.weight"), "{err}");

    // No directory at all.
    let err = Network::load(&dir.path().join("nope"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.toml"), "{err}");
}

#[test]
fn a_frame_of_another_size_is_resized_to_the_input_width() {
    use sketchgrasp_detector::resize::{input_size_for, resize_rgb8};
    let mut cfg = ModelConfig::paper();
    cfg.trunk = TrunkConfig::resnet18(4);
    cfg.input.width = 64;
    cfg.input.height = 48;
    let net = Network::random(&cfg, 3).unwrap();
    let frame: Vec<u8> = (0..128 * 96 * 3).map(|i| (i * 37 % 251) as u8).collect();
    let (fc, seen) = net.encode_frame(&frame, 128, 96).unwrap();
    assert_eq!(seen, (64, 48));
    assert_eq!(input_size_for(&cfg, 128, 96), seen);
    let small = resize_rgb8(&frame, 128, 96, 64, 48);
    assert_eq!(fc, net.encode_image(&small, 64, 48).unwrap());
    // A frame of the input size goes through unchanged.
    let (fc, seen) = net.encode_frame(&small, 64, 48).unwrap();
    assert_eq!(seen, (64, 48));
    assert_eq!(fc, net.encode_image(&small, 64, 48).unwrap());
    // A buffer that does not match its size is named.
    let err = net.encode_frame(&frame, 128, 95).unwrap_err().to_string();
    assert!(err.contains("128×95"), "{err}");
}
