//! The calibration reader's unit tests: each check and each number written back.

use saphyr::Scalar;

use super::yaml::*;
use super::*;

fn read_back(yaml: &str) -> Yaml<'static> {
    let docs = Yaml::load_from_str(&format!("v: {yaml}\n")).unwrap();
    let v = docs[0].as_mapping_get("v").unwrap().clone();
    // Owned text: the test holds it past the source string.
    match v {
        Yaml::Value(Scalar::String(s)) => {
            Yaml::Value(Scalar::String(std::borrow::Cow::Owned(s.into_owned())))
        }
        Yaml::Value(Scalar::Integer(i)) => Yaml::Value(Scalar::Integer(i)),
        Yaml::Value(Scalar::FloatingPoint(f)) => Yaml::Value(Scalar::FloatingPoint(f)),
        other => panic!("{yaml} read back as {other:?}"),
    }
}

#[test]
fn yaml_f64_reads_back_bit_for_bit_and_always_as_a_float() {
    let values = [
        0.0,
        -0.0,
        1.0,
        500.0,
        629.79408,
        0.1 + 0.2,
        -0.223785,
        1e-7,
        -3.5e-12,
        1.5e21,
        1e300,
        f64::MIN_POSITIVE,
        5e-324,
        f64::MAX,
    ];
    for v in values {
        let text = yaml_f64(v);
        assert!(text.contains('.'), "{text} has no decimal point");
        if let Some((_, exp)) = text.split_once('e') {
            assert!(exp.starts_with('+') || exp.starts_with('-'), "{text}");
        }
        let Yaml::Value(Scalar::FloatingPoint(back)) = read_back(&text) else {
            panic!("{text} did not read back as a float");
        };
        assert_eq!(back.into_inner().to_bits(), v.to_bits(), "{text}");
    }
    assert_eq!(yaml_f64(1e-7), "1.0e-7");
    assert_eq!(yaml_f64(1.5e21), "1.5e+21");
    assert_eq!(yaml_f64(640.0), "640.0");
}

#[test]
fn yaml_string_reads_back_as_the_same_string() {
    for s in [
        "narrow_stereo",
        "logitech/c920-1.0",
        "",
        "yes",
        "Null",
        "123",
        "1.5",
        "my camera: left #2",
        "- dash",
        "quote \" and \\ backslash",
        "tab\tand\nnewline",
        "caméra",
        "[x]",
    ] {
        let text = yaml_string(s);
        let Yaml::Value(Scalar::String(back)) = read_back(&text) else {
            panic!("{s:?} written as {text} did not read back as a string");
        };
        assert_eq!(back, s, "written as {text}");
    }
    assert_eq!(yaml_string("plumb_bob"), "plumb_bob");
}

fn k(fx: f64, fy: f64, cx: f64, cy: f64) -> [f64; 9] {
    [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
}

fn check(k: &[f64], size: (u32, u32)) -> Result<Calibration, CalibError> {
    finish(
        CalibFormat::Ros,
        None,
        size,
        ("camera_matrix", k),
        "plumb_bob".into(),
        ("distortion_coefficients", vec![0.1, -0.2, 0.0, 0.0, 0.0]),
    )
}

#[test]
fn intrinsics_scale_with_the_frame_size_per_axis() {
    let cal = check(&k(600.0, 620.0, 320.0, 240.0), (640, 480)).unwrap();
    let same = cal.intrinsics_at(640, 480);
    assert_eq!(
        (same.fx, same.fy, same.cx, same.cy),
        (600.0, 620.0, 320.0, 240.0)
    );
    let half = cal.intrinsics_at(320, 240);
    assert_eq!(
        (half.fx, half.fy, half.cx, half.cy),
        (300.0, 310.0, 160.0, 120.0)
    );
    let double = cal.intrinsics_at(1280, 960);
    assert_eq!((double.fx, double.cy), (1200.0, 480.0));
    // Another aspect ratio: each axis by its own factor.
    let wide = cal.intrinsics_at(640, 240);
    assert_eq!(
        (wide.fx, wide.fy, wide.cx, wide.cy),
        (600.0, 310.0, 320.0, 120.0)
    );
    // A 4:3 calibration at 1280×720 (stretched): x by 2, y by 1.5.
    let hd = cal.intrinsics_at(1280, 720);
    assert_eq!((hd.fx, hd.fy, hd.cx, hd.cy), (1200.0, 930.0, 640.0, 360.0));
}

#[test]
fn focal_lengths_must_be_finite_and_positive() {
    for (bad, shown) in [
        (0.0, "0"),
        (-600.0, "-600"),
        (f64::NAN, "NaN"),
        (f64::INFINITY, "inf"),
    ] {
        let err = check(&k(bad, 600.0, 320.0, 240.0), (640, 480)).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("camera_matrix: fx is {shown}; a focal length must be finite and positive")
        );
        let err = check(&k(600.0, bad, 320.0, 240.0), (640, 480)).unwrap_err();
        assert!(err.to_string().starts_with("camera_matrix: fy is"), "{err}");
    }
    assert!(focal_length("k", "fx", f64::MIN_POSITIVE).is_ok());
}

#[test]
fn principal_point_must_lie_in_the_image() {
    for (cx, cy) in [(0.0, 0.0), (640.0, 480.0), (319.5, 239.5)] {
        assert!(
            check(&k(600.0, 600.0, cx, cy), (640, 480)).is_ok(),
            "{cx} {cy}"
        );
    }
    let err = check(&k(600.0, 600.0, 640.5, 240.0), (640, 480)).unwrap_err();
    assert_eq!(
        err.to_string(),
        "camera_matrix: cx is 640.5, outside the image (0 to 640 pixels wide)"
    );
    let err = check(&k(600.0, 600.0, 320.0, -1.0), (640, 480)).unwrap_err();
    assert_eq!(
        err.to_string(),
        "camera_matrix: cy is -1, outside the image (0 to 480 pixels high)"
    );
    let err = check(&k(600.0, 600.0, f64::NAN, 240.0), (640, 480)).unwrap_err();
    assert_eq!(
        err.to_string(),
        "camera_matrix: cx is NaN, not a finite number"
    );
}

#[test]
fn camera_matrix_must_be_a_pinhole_matrix_without_skew() {
    let mut skewed = k(600.0, 600.0, 320.0, 240.0);
    skewed[1] = 0.5;
    let err = check(&skewed, (640, 480)).unwrap_err();
    assert!(
        err.to_string()
            .starts_with("camera_matrix: skew (data[1]) is 0.5"),
        "{err}"
    );
    let mut scaled = k(600.0, 600.0, 320.0, 240.0);
    scaled[8] = 2.0;
    let err = check(&scaled, (640, 480)).unwrap_err();
    assert!(
        err.to_string().contains("not a pinhole camera matrix"),
        "{err}"
    );
    let mut nan = k(600.0, 600.0, 320.0, 240.0);
    nan[7] = f64::NAN;
    let err = check(&nan, (640, 480)).unwrap_err();
    assert_eq!(
        err.to_string(),
        "camera_matrix: data[7] is NaN, not a finite number"
    );
}

#[test]
fn image_sides_are_1_to_16384() {
    assert_eq!(check_side("image_width", 1).unwrap(), 1);
    assert_eq!(check_side("image_width", 16384).unwrap(), 16384);
    for bad in [0, -640, 16385, i64::MAX] {
        let err = check_side("image_width", bad).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("image_width: {bad} pixels; an image side must be 1 to 16384")
        );
    }
}

#[test]
fn matrix_data_length_must_be_rows_times_cols() {
    assert!(check_len("camera_matrix", 3, 3, 9).is_ok());
    assert!(check_len("distortion_coefficients", 1, 0, 0).is_ok());
    let err = check_len("camera_matrix", 3, 3, 8).unwrap_err();
    assert_eq!(
        err.to_string(),
        "camera_matrix: data has 8 values, a 3×3 matrix needs 9"
    );
    let err = check_len("m", u64::MAX, 2, 4).unwrap_err();
    assert!(err.to_string().ends_with("needs more"), "{err}");
}

#[test]
fn distortion_must_be_finite() {
    let err = finish(
        CalibFormat::OpenCv,
        None,
        (640, 480),
        ("cameraMatrix", &k(600.0, 600.0, 320.0, 240.0)),
        "plumb_bob".into(),
        ("distCoeffs", vec![0.1, f64::INFINITY, 0.0, 0.0]),
    )
    .unwrap_err();
    assert_eq!(
        err.to_string(),
        "distCoeffs: data[1] is inf, not a finite number"
    );
}

#[test]
fn alias_note_lists_the_other_names() {
    assert_eq!(alias_note(&[]), "");
    assert_eq!(
        alias_note(&DISTORTION_KEYS[1..]),
        " (also read as `distCoeffs` or `dist_coeffs`)"
    );
}
