//! Calibration files as real tools write them (`tests/fixtures/`): a ROS camera_info file of a
//! 640×480 webcam, the same calibration as OpenCV's calibration sample writes it, and bad files,
//! each wrong in one place whose key the error must name.

use std::path::{Path, PathBuf};

use sketchgrasp_camera::calib::{self, CalibError, CalibFormat, Calibration, MAX_FILE_BYTES};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn text(name: &str) -> String {
    std::fs::read_to_string(fixture(name)).unwrap()
}

const ROS: &str = "webcam_640x480_ros.yaml";
const OPENCV: &str = "webcam_640x480_opencv.yml";

/// The message of parsing `text`, which must fail.
fn parse_error(text: &str) -> String {
    match calib::parse(text) {
        Ok(cal) => panic!("parsed: {cal:?}"),
        Err(e) => e.to_string(),
    }
}

/// The message of loading a fixture, which must fail; it names the file first.
fn load_error(name: &str) -> String {
    let err = calib::load(&fixture(name)).unwrap_err();
    let message = err.to_string();
    assert!(
        message.starts_with(&fixture(name).display().to_string()),
        "{message}"
    );
    message
}

#[test]
fn ros_camera_info_parses() {
    let cal = calib::load(&fixture(ROS)).unwrap();
    assert_eq!(
        cal,
        Calibration {
            format: CalibFormat::Ros,
            camera_name: Some("head_camera".into()),
            width: 640,
            height: 480,
            fx: 621.38027,
            fy: 622.02475,
            cx: 318.04321,
            cy: 243.57198,
            distortion_model: "plumb_bob".into(),
            distortion: vec![0.108614, -0.223785, 0.001372, -0.000958, 0.0],
        }
    );
}

#[test]
fn ros_round_trip_is_identical() {
    let cal = calib::parse(&text(ROS)).unwrap();
    let yaml = cal.to_ros_yaml();
    let back = calib::parse(&yaml).unwrap();
    assert_eq!(back, cal, "{yaml}");
    // And once more: the written file is a fixed point.
    assert_eq!(back.to_ros_yaml(), yaml);
    assert!(
        yaml.contains("projection_matrix:\n  rows: 3\n  cols: 4\n"),
        "{yaml}"
    );
}

#[test]
fn round_trip_keeps_awkward_names_and_numbers() {
    let mut cal = calib::parse(&text(ROS)).unwrap();
    cal.camera_name = Some("lab cam: #2 \"left\"".into());
    cal.distortion_model = "rational_polynomial".into();
    cal.distortion = vec![1e-7, -3.5e-12, 0.1 + 0.2, -0.0, 2.0, 1e-300, 123456.0, -1.5];
    cal.fx = 1.0 / 3.0 * 1000.0;
    let back = calib::parse(&cal.to_ros_yaml()).unwrap();
    assert_eq!(back, cal, "{}", cal.to_ros_yaml());
    // Without a name there is no camera_name key, and none is read back.
    cal.camera_name = None;
    assert!(!cal.to_ros_yaml().contains("camera_name"));
    assert_eq!(calib::parse(&cal.to_ros_yaml()).unwrap(), cal);
}

#[test]
fn opencv_filestorage_parses() {
    let cal = calib::load(&fixture(OPENCV)).unwrap();
    assert_eq!(cal.format, CalibFormat::OpenCv);
    assert_eq!(cal.camera_name, None);
    assert_eq!((cal.width, cal.height), (640, 480));
    assert_eq!(
        (cal.fx, cal.fy, cal.cx, cal.cy),
        (
            621.3802734375,
            622.024755859375,
            318.043212890625,
            243.57198486328125
        )
    );
    assert_eq!(cal.distortion_model, "plumb_bob");
    assert_eq!(
        cal.distortion,
        vec![0.108614, -0.223785, 0.001372, -0.000958, 0.0]
    );
    // Written as ROS, it reads back the same but for the format.
    let back = calib::parse(&cal.to_ros_yaml()).unwrap();
    assert_eq!(
        back,
        Calibration {
            format: CalibFormat::Ros,
            ..cal
        }
    );
}

#[test]
fn opencv_accepts_the_samples_other_names() {
    let original = text(OPENCV);
    for (k, d) in [
        ("cameraMatrix", "distCoeffs"),
        ("cameraMatrix", "dist_coeffs"),
        ("camera_matrix", "distCoeffs"),
    ] {
        let renamed = original
            .replace("camera_matrix:", &format!("{k}:"))
            .replace("distortion_coefficients:", &format!("{d}:"));
        let cal = calib::parse(&renamed).unwrap();
        assert_eq!(cal.format, CalibFormat::OpenCv, "{k} {d}");
        assert_eq!(cal.fx, 621.3802734375);
        assert_eq!(cal.distortion.len(), 5);
    }
}

#[test]
fn opencv_is_recognised_without_its_directive_and_with_a_local_tag() {
    let original = text(OPENCV);
    let bare = original.replacen("%YAML:1.0\n---\n", "", 1);
    assert_eq!(calib::parse(&bare).unwrap().format, CalibFormat::OpenCv);
    let crlf = original.replace('\n', "\r\n");
    assert_eq!(
        calib::parse(&crlf).unwrap(),
        calib::parse(&original).unwrap()
    );
    let local_tag = original.replace("!!opencv-matrix", "!opencv-matrix");
    assert_eq!(
        calib::parse(&local_tag).unwrap(),
        calib::parse(&original).unwrap()
    );
}

#[test]
fn opencv_distortion_model_follows_the_coefficient_count() {
    let original = text(OPENCV);
    let with = |rows: usize, data: &str| {
        let start = original.find("distortion_coefficients:").unwrap();
        let end = original.find("avg_reprojection_error").unwrap();
        let d = format!(
            "distortion_coefficients: !!opencv-matrix\n   rows: {rows}\n   cols: 1\n   dt: d\n   data: [ {data} ]\n"
        );
        format!("{}{d}{}", &original[..start], &original[end..])
    };
    let model = |n: usize| {
        let data = vec!["0.01"; n].join(", ");
        calib::parse(&with(n, &data)).map(|c| c.distortion_model)
    };
    assert_eq!(model(4).unwrap(), "plumb_bob");
    assert_eq!(model(8).unwrap(), "rational_polynomial");
    assert_eq!(model(14).unwrap(), "opencv");
    assert_eq!(
        model(6).unwrap_err().to_string(),
        "distortion_coefficients: 6 coefficients; OpenCV's models have 4, 5, 8, 12 or 14"
    );
}

#[test]
fn intrinsics_are_scaled_to_the_published_frame() {
    let cal = calib::load(&fixture(ROS)).unwrap();
    let full = cal.intrinsics_at(640, 480);
    assert_eq!(
        (full.fx, full.fy, full.cx, full.cy),
        (
            621.38027_f64 as f32,
            622.02475_f64 as f32,
            318.04321_f64 as f32,
            243.57198_f64 as f32
        )
    );
    let half = cal.intrinsics_at(320, 240);
    assert_eq!(
        (half.fx, half.fy, half.cx, half.cy),
        (
            (621.38027_f64 / 2.0) as f32,
            (622.02475_f64 / 2.0) as f32,
            (318.04321_f64 / 2.0) as f32,
            (243.57198_f64 / 2.0) as f32
        )
    );
    let hd = cal.intrinsics_at(1280, 960);
    assert_eq!(hd.fx, (621.38027_f64 * 2.0) as f32);
    assert_eq!(hd.cy, (243.57198_f64 * 2.0) as f32);
}

#[test]
fn a_matrix_with_too_few_values_names_its_key() {
    assert!(load_error("bad_camera_matrix_8_values.yaml")
        .ends_with(": camera_matrix: data has 8 values, a 3×3 matrix needs 9"));
}

#[test]
fn a_principal_point_outside_the_image_names_it() {
    assert!(load_error("bad_principal_point.yaml")
        .ends_with(": camera_matrix: cx is 700, outside the image (0 to 640 pixels wide)"));
}

#[test]
fn bad_yaml_gives_the_parsers_line() {
    let message = load_error("bad_not_yaml.yaml");
    // The unclosed list is on line 14; the parser notices where it cannot go on.
    assert!(message.contains("not valid YAML: "), "{message}");
    assert!(message.contains(" at line 1"), "{message}");
    let CalibError::InFile { error, .. } = calib::load(&fixture("bad_not_yaml.yaml")).unwrap_err()
    else {
        panic!("not in a file")
    };
    let CalibError::Yaml { line, .. } = *error else {
        panic!("not a YAML error: {error}")
    };
    assert!((14..=17).contains(&line), "line {line}");
    // OpenCV's directive line is blanked, not removed: the lines stay the file's.
    let opencv = text(OPENCV).replace("flags: 0", "flags: [0");
    let CalibError::Yaml { line, .. } = calib::parse(&opencv).unwrap_err() else {
        panic!("not a YAML error")
    };
    assert!((10..=12).contains(&line), "line {line}");
}

#[test]
fn another_calibration_format_is_unknown() {
    let message = load_error("bad_unknown_format.yaml");
    assert!(
        message.contains(": unknown format: no `camera_matrix`"),
        "{message}"
    );
    assert!(parse_error("").contains("unknown format: the file is empty"));
    assert!(parse_error("[1, 2, 3]").contains("unknown format: the file's top level"));
    assert!(parse_error("a: 1\n---\nb: 2\n").contains("2 YAML documents"));
}

#[test]
fn missing_keys_are_named() {
    assert_eq!(
        load_error("bad_missing_distortion.yml")
            .rsplit_once(": ")
            .unwrap()
            .1,
        "missing key `distortion_coefficients` (also read as `distCoeffs` or `dist_coeffs`)"
    );
    let ros = text(ROS);
    let without = |key: &str| {
        let mut out = String::new();
        let mut skip = false;
        for line in ros.lines() {
            if !line.starts_with(' ') {
                skip = line.starts_with(&format!("{key}:"));
            }
            if !skip {
                out += line;
                out += "\n";
            }
        }
        out
    };
    for key in [
        "image_width",
        "image_height",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
    ] {
        assert_eq!(parse_error(&without(key)), format!("missing key `{key}`"));
    }
    // Optional in ROS files: the name, the rectification and the projection.
    for key in ["camera_name", "rectification_matrix", "projection_matrix"] {
        calib::parse(&without(key)).unwrap();
    }
    let opencv = text(OPENCV).replace("camera_matrix:", "intrinsics:");
    assert_eq!(
        parse_error(&opencv),
        "missing key `camera_matrix` (also read as `cameraMatrix`)"
    );
    let no_data = ros.replacen("  data: [0.108614", "  values: [0.108614", 1);
    assert_eq!(
        parse_error(&no_data),
        "missing key `distortion_coefficients.data`"
    );
}

/// Each changed file is refused with exactly its message.
fn assert_refused<S: Into<String>>(cases: impl IntoIterator<Item = (String, S)>) {
    for (t, want) in cases {
        assert_eq!(parse_error(&t), want.into(), "{t}");
    }
}

#[test]
fn bad_focal_lengths_are_named() {
    let ros = text(ROS);
    let fx = |bad: &str, shown: &str| {
        (
            ros.replacen("621.38027", bad, 1),
            format!("camera_matrix: fx is {shown}; a focal length must be finite and positive"),
        )
    };
    let fy = (
        ros.replacen("622.02475", "-1", 1),
        "camera_matrix: fy is -1; a focal length must be finite and positive".to_string(),
    );
    assert_refused([
        fx(".nan", "NaN"),
        fx(".inf", "inf"),
        fx("-621.38027", "-621.38027"),
        fx("0.", "0"),
        fy,
    ]);
}

#[test]
fn bad_image_sizes_are_named() {
    let ros = text(ROS);
    // The file with `key`'s line set to `bad`.
    let side = |key: &str, bad: &str| {
        let t = ros
            .lines()
            .map(|l| match l.starts_with(&format!("{key}:")) {
                true => format!("{key}: {bad}\n"),
                false => format!("{l}\n"),
            })
            .collect::<String>();
        (
            t,
            format!("{key}: {bad} pixels; an image side must be 1 to 16384"),
        )
    };
    let fraction = (
        ros.replace("image_width: 640", "image_width: 640.5"),
        "image_width: 640.5 is not a whole number of pixels".to_string(),
    );
    assert_refused([
        side("image_width", "0"),
        side("image_height", "0"),
        side("image_width", "16385"),
        side("image_height", "-480"),
        fraction,
    ]);
}

#[test]
fn bad_matrices_are_named() {
    let ros = text(ROS);
    // (what to replace, with what, the message)
    let cases = [
        (
            "  rows: 3\n  cols: 3\n",
            "  rows: 3\n  cols: 4\n",
            "camera_matrix: 3×4, it must be 3×3",
        ),
        (
            "  cols: 5\n",
            "  cols: 4\n",
            "distortion_coefficients: data has 5 values, a 1×4 matrix needs 4",
        ),
        (
            "  data: [0.108614, -0.223785, 0.001372, -0.000958, 0.000000]",
            "  data: 0",
            "distortion_coefficients: data is 0, not a list of numbers",
        ),
        (
            "0.001372",
            "abc",
            "distortion_coefficients: data[2] is \"abc\", not a number",
        ),
        (
            "-0.000958",
            ".nan",
            "distortion_coefficients: data[3] is NaN, not a finite number",
        ),
        (
            "  cols: 4\n",
            "  cols: x\n",
            "projection_matrix: cols is \"x\", not a whole number",
        ),
        (
            "631.64282",
            ".inf",
            "projection_matrix: data[0] is inf, not a finite number",
        ),
        (
            "distortion_model: plumb_bob",
            "distortion_model: [plumb_bob]",
            "distortion_model: not a name",
        ),
        (
            "camera_matrix:\n  rows: 3\n  cols: 3\n  data:",
            "camera_matrix:",
            "camera_matrix: a list is not a matrix (a mapping with rows, cols and data)",
        ),
    ];
    assert_refused(cases.map(|(from, to, want)| (ros.replacen(from, to, 1), want)));
    // One row or one column, for distortion.
    let square = ros
        .replacen("  rows: 1\n  cols: 5\n", "  rows: 2\n  cols: 3\n", 1)
        .replacen(
            "[0.108614, -0.223785, 0.001372, -0.000958, 0.000000]",
            "[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]",
            1,
        );
    assert_eq!(
        parse_error(&square),
        "distortion_coefficients: 2×3, it must be one row or one column"
    );
}

/// A per-test file in the temporary directory, removed when dropped.
struct TempFile(PathBuf);

impl TempFile {
    fn new(tag: &str) -> Self {
        Self(std::env::temp_dir().join(format!("sgcalib-{tag}-{}.yaml", std::process::id())))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[test]
fn a_file_over_1_mib_is_refused_unread() {
    let file = TempFile::new("large");
    // A valid calibration padded with a comment past the limit: refused by its size alone.
    let mut big = text(ROS);
    big += "#";
    big += &" ".repeat(MAX_FILE_BYTES as usize);
    std::fs::write(&file.0, &big).unwrap();
    let err = calib::load(&file.0).unwrap_err();
    assert!(matches!(err, CalibError::TooLarge { size, .. } if size == big.len() as u64));
    assert!(
        err.to_string()
            .ends_with("bytes, over the 1 MiB (1048576 bytes) a calibration file may have"),
        "{err}"
    );
    // Just at the limit it is read.
    let at_limit = format!(
        "{}#{}",
        text(ROS),
        " ".repeat(MAX_FILE_BYTES as usize - text(ROS).len() - 1)
    );
    std::fs::write(&file.0, &at_limit).unwrap();
    calib::load(&file.0).unwrap();
}

#[test]
fn unreadable_files_name_the_path() {
    let missing = fixture("no_such_file.yaml");
    let message = calib::load(&missing).unwrap_err().to_string();
    assert!(
        message.starts_with(&format!("cannot read {}: ", missing.display())),
        "{message}"
    );
    let file = TempFile::new("binary");
    std::fs::write(&file.0, [0xff, 0xfe, 0x00, 0x80]).unwrap();
    let message = calib::load(&file.0).unwrap_err().to_string();
    assert!(message.starts_with("cannot read "), "{message}");
    assert!(message.contains("UTF-8"), "{message}");
}
