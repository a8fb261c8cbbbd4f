//! The safetensors loader on files the tests write: good files in f32/f16/bf16 and each bad case.

use sketchgrasp_model::{average, save_safetensors, NamedTensor, Weights, WeightsError};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A fresh temp dir and the path of `name` inside it (the dir lives as long as the guard).
fn scratch(name: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    (dir, path)
}

/// Writes raw safetensors (any dtype) with the crate's own serialiser.
fn write_raw(path: &Path, tensors: &[(&str, safetensors::Dtype, Vec<usize>, Vec<u8>)]) {
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(n, d, s, b)| {
            (
                n.to_string(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        })
        .collect();
    safetensors::serialize_to_file(views, None::<HashMap<String, String>>, path).unwrap();
}

#[test]
fn f32_round_trip_take_and_finish() {
    let (_dir, path) = scratch("w.safetensors");
    let a: Vec<f32> = (0..6).map(|i| i as f32 * 0.5 - 1.0).collect();
    save_safetensors(
        &path,
        &[
            ("conv1.weight", &[2, 3], &a),
            ("bn1.bias", &[2], &[1.0, -2.0]),
        ],
    )
    .unwrap();
    let mut w = Weights::load(&path).unwrap();
    assert_eq!(w.names().collect::<Vec<_>>(), ["bn1.bias", "conv1.weight"]);
    assert_eq!(w.take("conv1.weight", &[2, 3]).unwrap(), a);
    match w.clone().finish() {
        Err(WeightsError::Unexpected { names, .. }) => assert_eq!(names, ["bn1.bias"]),
        other => panic!("{other:?}"),
    }
    assert_eq!(w.take("bn1.bias", &[2]).unwrap(), [1.0, -2.0]);
    w.finish().unwrap();
}

#[test]
fn f16_and_bf16_convert_to_f32() {
    let (_dir, path) = scratch("h.safetensors");
    let vals = [0.0f32, 1.0, -2.5, 65504.0, 0.333_251_95];
    let f16: Vec<u8> = vals
        .iter()
        .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
        .collect();
    let bf16: Vec<u8> = vals
        .iter()
        .flat_map(|v| half::bf16::from_f32(*v).to_le_bytes())
        .collect();
    write_raw(
        &path,
        &[
            ("a", safetensors::Dtype::F16, vec![5], f16),
            ("b", safetensors::Dtype::BF16, vec![5, 1], bf16),
        ],
    );
    let mut w = Weights::load(&path).unwrap();
    let a = w.take("a", &[5]).unwrap();
    assert_eq!(a, vals.map(|v| half::f16::from_f32(v).to_f32()));
    assert_eq!(a[..4], [0.0, 1.0, -2.5, 65504.0]);
    let b = w.take("b", &[5, 1]).unwrap();
    assert_eq!(b, vals.map(|v| half::bf16::from_f32(v).to_f32()));
    assert_eq!(b[2], -2.5);
}

#[test]
fn missing_tensor_is_named() {
    let (_dir, path) = scratch("w.safetensors");
    save_safetensors(&path, &[("x", &[1], &[1.0])]).unwrap();
    let mut w = Weights::load(&path).unwrap();
    let e = w.take("layer1.0.conv1.weight", &[1]).unwrap_err();
    assert!(matches!(e, WeightsError::Missing { ref name, .. } if name == "layer1.0.conv1.weight"));
    assert!(e.to_string().contains("layer1.0.conv1.weight"), "{e}");
}

#[test]
fn a_nan_or_infinite_weight_is_refused_by_name() {
    let (_dir, path) = scratch("w.safetensors");
    save_safetensors(
        &path,
        &[
            ("a", &[3], &[1.0, f32::NAN, 2.0]),
            ("b", &[1], &[f32::INFINITY]),
        ],
    )
    .unwrap();
    let mut w = Weights::load(&path).unwrap();
    let e = w.take("a", &[3]).unwrap_err().to_string();
    assert!(
        e.contains("`a`") && e.contains("value 1 of 3") && e.contains("NaN"),
        "{e}"
    );
    let e = w.take("b", &[1]).unwrap_err().to_string();
    assert!(e.contains("`b`") && e.contains("inf"), "{e}");
}

#[test]
fn wrong_shape_is_named_with_both_shapes() {
    let (_dir, path) = scratch("w.safetensors");
    save_safetensors(&path, &[("conv1.weight", &[2, 3], &[0.0; 6])]).unwrap();
    let mut w = Weights::load(&path).unwrap();
    let e = w.take("conv1.weight", &[3, 2]).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("conv1.weight") && msg.contains("[2, 3]") && msg.contains("[3, 2]"),
        "{msg}"
    );
}

#[test]
fn integer_dtype_is_rejected_by_name() {
    let (dir, path) = scratch("i.safetensors");
    write_raw(
        &path,
        &[
            (
                "ok",
                safetensors::Dtype::F32,
                vec![1],
                1.0f32.to_le_bytes().to_vec(),
            ),
            (
                "bn1.running_mean",
                safetensors::Dtype::I32,
                vec![2],
                vec![0; 8],
            ),
        ],
    );
    // ... but torchvision's int64 BN step counters are skipped, not errors.
    let counter = dir.path().join("c.safetensors");
    write_raw(
        &counter,
        &[(
            "bn1.num_batches_tracked",
            safetensors::Dtype::I64,
            vec![],
            vec![0; 8],
        )],
    );
    let w = Weights::load(&counter).unwrap();
    assert_eq!(w.names().count(), 0);
    let e = Weights::load(&path).unwrap_err();
    assert!(
        matches!(e, WeightsError::Dtype { ref name, ref dtype, .. } if name == "bn1.running_mean" && dtype == "I32"),
        "{e:?}"
    );
    assert!(e.to_string().contains("bn1.running_mean"), "{e}");
}

#[test]
fn truncated_and_garbage_files_are_errors() {
    let (dir, path) = scratch("w.safetensors");
    save_safetensors(&path, &[("a", &[64], &[1.0; 64]), ("b", &[4], &[2.0; 4])]).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    for cut in [0, 4, 8, 20, bytes.len() / 2, bytes.len() - 1] {
        let e = Weights::from_bytes(&bytes[..cut], "cut.safetensors").unwrap_err();
        assert!(
            matches!(e, WeightsError::Format { .. }),
            "cut at {cut}: {e:?}"
        );
        assert!(e.to_string().contains("cut.safetensors"));
    }
    let e = Weights::from_bytes(b"definitely not safetensors", "junk").unwrap_err();
    assert!(matches!(e, WeightsError::Format { .. }));
    let e = Weights::load(&dir.path().join("absent.safetensors")).unwrap_err();
    assert!(matches!(e, WeightsError::Io { .. }) && e.to_string().contains("absent.safetensors"));
}

#[test]
fn writer_rejects_inconsistent_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let e = save_safetensors(&dir.path().join("w"), &[("t", &[2, 2], &[0.0; 3])]).unwrap_err();
    assert!(e.to_string().contains("`t`"), "{e}");
}

/// An in-memory store from `(name, shape, data)`.
fn store(source: &str, tensors: &[(&str, &[usize], &[f32])]) -> Weights {
    let named = tensors
        .iter()
        .map(|(n, s, d)| NamedTensor::new(*n, s.to_vec(), d.to_vec()));
    Weights::from_tensors(source, named).unwrap()
}

#[test]
fn average_is_the_element_wise_mean_and_names_what_differs() {
    let data: Vec<Vec<f32>> = (0..3)
        .map(|k| {
            (0..6)
                .map(|i| (i * 7 + k * 13) as f32 * 0.37 - 5.0)
                .collect()
        })
        .collect();
    let stores: Vec<Weights> = (0..3)
        .map(|k| {
            store(
                &format!("w{k}"),
                &[
                    ("conv.weight", &[2, 3], &data[k]),
                    ("bn.bias", &[1], &[k as f32]),
                ],
            )
        })
        .collect();
    let mean = average(&stores).unwrap();
    let by_name = |n: &str| mean.iter().find(|t| t.name == n).unwrap().clone();
    let conv = by_name("conv.weight");
    assert_eq!(conv.shape, vec![2, 3]);
    for i in 0..6 {
        let naive = (data[0][i] + data[1][i] + data[2][i]) / 3.0;
        assert!(
            (conv.data[i] - naive).abs() <= 1e-6 * naive.abs().max(1.0),
            "{i}"
        );
    }
    assert_eq!(by_name("bn.bias").data, vec![1.0]);
    assert_eq!(mean.len(), 2);
    // One file is its own average.
    assert_eq!(
        average(&stores[..1])
            .unwrap()
            .iter()
            .find(|t| t.name == "conv.weight")
            .unwrap()
            .data,
        data[0]
    );

    let other_shape = store(
        "odd",
        &[
            ("conv.weight", &[3, 2], &data[0]),
            ("bn.bias", &[1], &[0.0]),
        ],
    );
    let e = average(&[stores[0].clone(), other_shape]).unwrap_err();
    assert!(
        matches!(e, WeightsError::Shape { ref name, .. } if name == "conv.weight"),
        "{e:?}"
    );
    assert!(e.to_string().contains("odd"), "{e}");
    let fewer = store("fewer", &[("conv.weight", &[2, 3], &data[0])]);
    let e = average(&[stores[0].clone(), fewer.clone()]).unwrap_err();
    assert!(
        e.to_string().contains("`bn.bias`") && e.to_string().contains("fewer"),
        "{e}"
    );
    let e = average(&[fewer, stores[0].clone()]).unwrap_err();
    assert!(
        e.to_string().contains("`bn.bias`") && e.to_string().contains("fewer"),
        "{e}"
    );
    assert!(average(&[])
        .unwrap_err()
        .to_string()
        .contains("nothing to average"));
}
