//! `sketchgrasp calib check` on the camera crate's calibration fixtures: what it prints for a
//! good file (text and `--json`), and the error and exit status for a bad one.

use std::path::PathBuf;
use std::process::{Command, Output};

const EXE: &str = env!("CARGO_BIN_EXE_sketchgrasp");

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../services/camera/tests/fixtures")
        .join(name)
}

fn check(args: &[&str], name: &str) -> Output {
    Command::new(EXE)
        .args(["calib", "check"])
        .args(args)
        .arg(fixture(name))
        .output()
        .unwrap()
}

fn stdout(out: &Output) -> String {
    String::from_utf8(out.stdout.clone()).unwrap()
}

#[test]
fn check_prints_a_ros_file_and_its_intrinsics() {
    let out = check(&[], "webcam_640x480_ros.yaml");
    assert!(out.status.success(), "{out:?}");
    let text = stdout(&out);
    for want in [
        "format:      ROS camera_info\n",
        "camera name: head_camera\n",
        "image size:  640×480\n",
        "fx fy:       621.38027 622.02475\n",
        "cx cy:       318.04321 243.57198\n",
        "distortion:  plumb_bob [0.108614, -0.223785, 0.001372, -0.000958, 0] (read, not applied",
        "at 640×480:  fx 621.380  fy 622.025  cx 318.043  cy 243.572\n",
        "at 320×240:  fx 310.690  fy 311.012  cx 159.022  cy 121.786\n",
    ] {
        assert!(text.contains(want), "no {want:?} in\n{text}");
    }
}

#[test]
fn check_json_is_one_object() {
    let out = check(&["--json"], "webcam_640x480_opencv.yml");
    assert!(out.status.success(), "{out:?}");
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["format"], "opencv");
    assert_eq!(v["camera_name"], serde_json::Value::Null);
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64()),
        (Some(640), Some(480))
    );
    assert_eq!(v["fx"].as_f64(), Some(621.3802734375));
    assert_eq!(v["cy"].as_f64(), Some(243.57198486328125));
    assert_eq!(v["distortion_model"], "plumb_bob");
    assert_eq!(v["distortion"].as_array().unwrap().len(), 5);
    assert_eq!(v["distortion_applied"], false);
    let at = v["intrinsics"].as_array().unwrap();
    assert_eq!(at.len(), 2);
    assert_eq!(
        (at[1]["width"].as_u64(), at[1]["height"].as_u64()),
        (Some(320), Some(240))
    );
    let half = at[1]["fx"].as_f64().unwrap();
    assert!((half - 621.3802734375 / 2.0).abs() < 1e-3, "{half}");
}

#[test]
fn check_a_bad_file_names_the_file_and_key_and_fails() {
    let name = "bad_camera_matrix_8_values.yaml";
    let out = check(&[], name);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(out.stdout.is_empty(), "{out:?}");
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(
        stderr,
        format!(
            "error: {}: camera_matrix: data has 8 values, a 3×3 matrix needs 9\n",
            fixture(name).display()
        )
    );
}
