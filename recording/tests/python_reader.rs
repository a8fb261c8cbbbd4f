//! The independent reader: the official Python `mcap` package (in the project's virtual
//! environment, made by `scripts/python-env.sh`) opens our files and checks schema names,
//! encodings, message counts and the Foxglove messages themselves (`scripts/mcap_check.py`).

use std::path::{Path, PathBuf};
use std::process::Command;

use sketchgrasp_recording::model::*;
use sketchgrasp_recording::schemas::*;
use sketchgrasp_recording::writer::{McapWriter, WriterOptions};

mod common;
use common::*;

fn scripts() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts")
}

/// The venv python, or `None` (with a loud message) when the environment cannot be made, which
/// only happens without access to the package index.
fn python() -> Option<PathBuf> {
    let out = Command::new("bash")
        .arg(scripts().join("python-env.sh"))
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "\n!!! SKIPPING the independent MCAP reader check: scripts/python-env.sh failed \
             (no network for pip?):\n{}\n",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    Some(PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()))
}

fn check(py: &Path, file: &Path, args: &[&str]) -> (bool, String) {
    let out = Command::new(py)
        .arg(scripts().join("mcap_check.py"))
        .arg(file)
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn python_mcap_reads_schemas_encodings_and_counts() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();

    // Every kind of stream, tensors and the robot's messages included.
    let path = dir.path().join("all.mcap");
    write_run(&path, 5, WriterOptions::default());
    let (ok, text) = check(
        &py,
        &path,
        &[
            "--expect",
            "/camera/frame/color=5",
            "--expect",
            "/camera/frame/depth=5",
            "--expect",
            "/camera/frame/calibration=5",
            "--expect",
            "/camera/frame/header=5",
            "--expect",
            "/grasp/detections=5",
            "--expect",
            "/grasp/detections/grasps=5",
            "--expect",
            "/sketch/query=1",
            "--expect",
            "/log=1",
        ],
    );
    assert!(ok, "{text}");

    let path = dir.path().join("robot.mcap");
    let mut w = McapWriter::create(&path, WriterOptions::default()).unwrap();
    let t = Tensor {
        header: header(0),
        dtype: DType::F32,
        shape: vec![1, 2, 2, 3],
        layout: "NHWC".into(),
        data: (0..12)
            .flat_map(|i: u32| (i as f32).to_le_bytes())
            .collect(),
    };
    w.write(
        &encode_tensor(TOPIC_IMAGE_FEATURES, SERVICE_IMAGE_FEATURES, &t),
        1,
        1,
    )
    .unwrap();
    let cmd = GraspCommand {
        header: header(0),
        valid: true,
        width_m: 0.04,
        ..Default::default()
    };
    w.write(&encode_command(&cmd), 2, 2).unwrap();
    let outcome = GraspOutcome {
        header: header(0),
        status: 1,
        grasp: Some(detections(0).grasps[0]),
        width_m: 0.04,
        grasped_category: "banana".into(),
        depth_source: 0,
    };
    w.write(&encode_outcome(&outcome), 3, 3).unwrap();
    w.finish().unwrap();
    let (ok, text) = check(
        &py,
        &path,
        &[
            "--expect",
            "/image/features=1",
            "--expect",
            "/grasp/command=1",
            "--expect",
            "/grasp/outcome=1",
        ],
    );
    assert!(ok, "{text}");

    // The checker can fail: a wrong count is reported.
    let (ok, text) = check(&py, &path, &["--expect", "/grasp/command=2"]);
    assert!(!ok && text.contains("expected 2"), "{text}");
}

#[test]
fn python_mcap_reads_what_a_killed_recorder_left() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let active = write_killed(&path, 3);
    let (ok, text) = check(&py, &active, &["--expect", "/camera/frame/color=3"]);
    assert!(!ok && text.contains("no summary"), "{text}");
    let (ok, text) = check(
        &py,
        &active,
        &["--allow-no-summary", "--expect", "/camera/frame/color=3"],
    );
    assert!(ok, "{text}");
}

#[test]
fn python_mcap_reads_the_sample_recording() {
    let Some(py) = python() else { return };
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../recordings/sample.mcap");
    let (ok, text) = check(
        &py,
        &path,
        &[
            "--expect",
            "/camera/frame/color=8",
            "--expect",
            "/sketch/query=8",
            "--expect",
            "/grasp/detections=8",
            "--expect",
            "/grasp/detections/grasps=8",
        ],
    );
    assert!(ok, "{text}");
}
