//! Camera calibration files: a real camera's pinhole intrinsics, read from the ROS
//! `camera_info` YAML (as ROS `camera_calibration` and `camera_info_manager` write it) or from
//! OpenCV's FileStorage YAML (`cv::FileStorage`, as OpenCV's calibration samples write it). The
//! format is told from the content.
//!
//! Only the pinhole part is used ([`Calibration::intrinsics_at`]). The distortion model and its
//! coefficients are read, checked and reported, but frames are **not** undistorted: they are used
//! as the camera delivers them.
//!
//! Every error names what was wrong and where: the file, the key, the value and what it should
//! be (`camera_matrix: data has 8 values, a 3×3 matrix needs 9`).

use std::io::Read as _;
use std::path::{Path, PathBuf};

use saphyr::{LoadableYamlNode, Scalar, Yaml};
use sketchgrasp_ipc_types::Intrinsics;

/// The largest calibration file [`load`] reads (1 MiB); larger ones are refused unread.
pub const MAX_FILE_BYTES: u64 = 1 << 20;

/// The largest image side a calibration may have, in pixels.
pub const MAX_SIDE: u32 = 16384;

/// The camera matrix's names in OpenCV files, the first being the one OpenCV's calibration
/// sample writes (and the ROS one).
const CAMERA_MATRIX_KEYS: &[&str] = &["camera_matrix", "cameraMatrix"];

/// The distortion coefficients' names in OpenCV files, the first as for the camera matrix.
const DISTORTION_KEYS: &[&str] = &["distortion_coefficients", "distCoeffs", "dist_coeffs"];

/// Which kind of file a calibration was read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CalibFormat {
    /// ROS `camera_info` YAML (`sensor_msgs/CameraInfo` as a file).
    Ros,
    /// OpenCV FileStorage YAML (`%YAML:1.0`, `!!opencv-matrix` values).
    OpenCv,
}

impl CalibFormat {
    /// The format's name as `sketchgrasp calib check` prints it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ros => "ROS camera_info",
            Self::OpenCv => "OpenCV FileStorage",
        }
    }
}

/// One camera's calibration: the image size it was made at, the pinhole intrinsics in pixels
/// at that size, and the lens distortion (reported, never applied to frames).
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// The file's format.
    pub format: CalibFormat,
    /// `camera_name`, where the file has one.
    pub camera_name: Option<String>,
    /// The image width the calibration was made at, in pixels.
    pub width: u32,
    /// The image height the calibration was made at, in pixels.
    pub height: u32,
    /// Focal length in x, in pixels at `width`×`height`.
    pub fx: f64,
    /// Focal length in y, in pixels at `width`×`height`.
    pub fy: f64,
    /// Principal point x, in pixels at `width`×`height`.
    pub cx: f64,
    /// Principal point y, in pixels at `width`×`height`.
    pub cy: f64,
    /// ROS's name of the distortion model: `plumb_bob`, `rational_polynomial`, `equidistant` or
    /// what the file says. OpenCV files do not name it: 4 or 5 coefficients read as `plumb_bob`,
    /// 8 as `rational_polynomial`, 12 or 14 (thin prism, tilt) as `opencv`.
    pub distortion_model: String,
    /// The distortion coefficients in the file's order (k1 k2 p1 p2 k3 ... for `plumb_bob`).
    pub distortion: Vec<f64>,
}

/// Why a calibration file could not be used. Each message is complete on its own (it has no
/// `source()` chain to follow).
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The file could not be opened or read (or is not UTF-8 text).
    #[error("cannot read {}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    /// The file is over [`MAX_FILE_BYTES`]; it was not read.
    #[error(
        "{}: {size} bytes, over the 1 MiB ({MAX_FILE_BYTES} bytes) a calibration file may have",
        path.display()
    )]
    TooLarge { path: PathBuf, size: u64 },
    /// What was wrong with the content of a file [`load`] read.
    #[error("{}: {error}", path.display())]
    InFile {
        path: PathBuf,
        error: Box<CalibError>,
    },
    /// The text is not YAML; `line` and `column` count from 1, as the parser reports them.
    #[error("not valid YAML: {message} at line {line}, column {column}")]
    Yaml {
        line: usize,
        column: usize,
        message: String,
    },
    /// Neither a ROS `camera_info` file nor an OpenCV FileStorage file.
    #[error("unknown format: {0}")]
    UnknownFormat(String),
    /// A required key is absent. `key` is a path (`camera_matrix.data`); `aliases` are the other
    /// names it is also read under.
    #[error("missing key `{key}`{}", alias_note(aliases))]
    Missing {
        key: String,
        aliases: &'static [&'static str],
    },
    /// A key is there but its value is unusable: `problem` says how.
    #[error("{key}: {problem}")]
    Invalid { key: String, problem: String },
}

fn alias_note(aliases: &[&str]) -> String {
    if aliases.is_empty() {
        String::new()
    } else {
        let names: Vec<String> = aliases.iter().map(|a| format!("`{a}`")).collect();
        format!(" (also read as {})", names.join(" or "))
    }
}

fn invalid(key: &str, problem: impl Into<String>) -> CalibError {
    CalibError::Invalid {
        key: key.to_string(),
        problem: problem.into(),
    }
}

fn missing(key: impl Into<String>) -> CalibError {
    CalibError::Missing {
        key: key.into(),
        aliases: &[],
    }
}

/// Reads and checks a calibration file (either format, told from the content). A file over
/// [`MAX_FILE_BYTES`] is refused before it is read; errors about the content name the file.
pub fn load(path: &Path) -> Result<Calibration, CalibError> {
    let io = |error| CalibError::Io {
        path: path.to_path_buf(),
        error,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let size = file.metadata().map_err(io)?.len();
    if size > MAX_FILE_BYTES {
        return Err(CalibError::TooLarge {
            path: path.to_path_buf(),
            size,
        });
    }
    // A file that grows, or a device that reports no size, is still cut at the limit.
    let mut text = String::new();
    let read = file
        .take(MAX_FILE_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(io)?;
    if read as u64 > MAX_FILE_BYTES {
        return Err(CalibError::TooLarge {
            path: path.to_path_buf(),
            size: read as u64,
        });
    }
    parse(&text).map_err(|error| CalibError::InFile {
        path: path.to_path_buf(),
        error: Box::new(error),
    })
}

/// Parses and checks a calibration file's text (either format, told from the content).
pub fn parse(text: &str) -> Result<Calibration, CalibError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    // OpenCV's `%YAML:1.0` is no valid YAML directive: the line is blanked (not removed, so
    // that the parser's line numbers stay those of the file).
    let first_line = text.lines().next().unwrap_or("");
    let opencv_header = first_line.trim_end().starts_with("%YAML:");
    let blanked;
    let text = if opencv_header {
        blanked = format!("\n{}", text.split_once('\n').map_or("", |(_, rest)| rest));
        blanked.as_str()
    } else {
        text
    };
    let docs = Yaml::load_from_str(text).map_err(|e| CalibError::Yaml {
        line: e.marker().line(),
        column: e.marker().col() + 1,
        message: e.info().to_string(),
    })?;
    let root = match docs.as_slice() {
        [] => return Err(CalibError::UnknownFormat("the file is empty".into())),
        [root] => untag(root),
        more => {
            return Err(CalibError::UnknownFormat(format!(
                "{} YAML documents, a calibration file has one",
                more.len()
            )))
        }
    };
    if !root.is_mapping() {
        return Err(CalibError::UnknownFormat(
            "the file's top level is not a mapping of keys to values".into(),
        ));
    }
    match detect(root, opencv_header)? {
        CalibFormat::Ros => parse_ros(root),
        CalibFormat::OpenCv => parse_opencv(root),
    }
}

/// The format of a file's top-level mapping: OpenCV when it starts with `%YAML:`, or its camera
/// matrix is an `!!opencv-matrix` (it has a `dt` key) or has an OpenCV-only name; ROS when it
/// has a ROS-only key or a plain `camera_matrix`.
fn detect(root: &Yaml, opencv_header: bool) -> Result<CalibFormat, CalibError> {
    if opencv_header {
        return Ok(CalibFormat::OpenCv);
    }
    let ros_only = [
        "distortion_model",
        "rectification_matrix",
        "projection_matrix",
    ];
    if ros_only.iter().any(|k| root.contains_mapping_key(k)) {
        return Ok(CalibFormat::Ros);
    }
    if let Some((name, k)) = find(root, CAMERA_MATRIX_KEYS) {
        let opencv_matrix = untag(k).contains_mapping_key("dt");
        return Ok(if opencv_matrix || name != CAMERA_MATRIX_KEYS[0] {
            CalibFormat::OpenCv
        } else {
            CalibFormat::Ros
        });
    }
    if find(root, DISTORTION_KEYS).is_some() {
        return Ok(CalibFormat::OpenCv);
    }
    Err(CalibError::UnknownFormat(
        "no `camera_matrix`: neither a ROS camera_info file (camera_matrix, distortion_model, \
         distortion_coefficients) nor an OpenCV FileStorage file (%YAML:1.0, \
         camera_matrix: !!opencv-matrix)"
            .into(),
    ))
}

fn parse_ros(root: &Yaml) -> Result<Calibration, CalibError> {
    let width = image_side(root, "image_width")?;
    let height = image_side(root, "image_height")?;
    let camera_name = optional_string(root, "camera_name")?;
    let k_node = root
        .as_mapping_get("camera_matrix")
        .ok_or_else(|| missing("camera_matrix"))?;
    let k = matrix(k_node, "camera_matrix", Some((3, 3)))?;
    let model = root
        .as_mapping_get("distortion_model")
        .ok_or_else(|| missing("distortion_model"))?;
    let distortion_model = scalar_string(model)
        .ok_or_else(|| invalid("distortion_model", "not a name"))?
        .to_string();
    let d_node = root
        .as_mapping_get("distortion_coefficients")
        .ok_or_else(|| missing("distortion_coefficients"))?;
    let distortion = vector(d_node, "distortion_coefficients")?;
    // Checked when present, not used: this crate publishes unrectified frames with K.
    for (key, shape) in [
        ("rectification_matrix", (3, 3)),
        ("projection_matrix", (3, 4)),
    ] {
        if let Some(node) = root.as_mapping_get(key) {
            let values = matrix(node, key, Some(shape))?;
            all_finite(key, &values)?;
        }
    }
    finish(
        CalibFormat::Ros,
        camera_name,
        (width, height),
        ("camera_matrix", &k),
        distortion_model,
        ("distortion_coefficients", distortion),
    )
}

fn parse_opencv(root: &Yaml) -> Result<Calibration, CalibError> {
    let width = image_side(root, "image_width")?;
    let height = image_side(root, "image_height")?;
    let camera_name = optional_string(root, "camera_name")?;
    let (k_key, k_node) = find(root, CAMERA_MATRIX_KEYS).ok_or(CalibError::Missing {
        key: CAMERA_MATRIX_KEYS[0].into(),
        aliases: &CAMERA_MATRIX_KEYS[1..],
    })?;
    let k = matrix(k_node, k_key, Some((3, 3)))?;
    let (d_key, d_node) = find(root, DISTORTION_KEYS).ok_or(CalibError::Missing {
        key: DISTORTION_KEYS[0].into(),
        aliases: &DISTORTION_KEYS[1..],
    })?;
    let distortion = vector(d_node, d_key)?;
    let distortion_model = match distortion.len() {
        4 | 5 => "plumb_bob",
        8 => "rational_polynomial",
        12 | 14 => "opencv",
        n => {
            return Err(invalid(
                d_key,
                format!("{n} coefficients; OpenCV's models have 4, 5, 8, 12 or 14"),
            ))
        }
    };
    finish(
        CalibFormat::OpenCv,
        camera_name,
        (width, height),
        (k_key, &k),
        distortion_model.to_string(),
        (d_key, distortion),
    )
}

/// Checks the camera matrix `k` (row-major 3×3) and the distortion and assembles the
/// calibration; `k.0` and `distortion.0` are the keys the values came from.
fn finish(
    format: CalibFormat,
    camera_name: Option<String>,
    (width, height): (u32, u32),
    k: (&str, &[f64]),
    distortion_model: String,
    distortion: (&str, Vec<f64>),
) -> Result<Calibration, CalibError> {
    let (k_key, k) = k;
    let (fx, fy, cx, cy) = (k[0], k[4], k[2], k[5]);
    focal_length(k_key, "fx", fx)?;
    focal_length(k_key, "fy", fy)?;
    principal_point(k_key, "cx", cx, width, "wide")?;
    principal_point(k_key, "cy", cy, height, "high")?;
    all_finite(k_key, k)?;
    if k[1] != 0.0 {
        return Err(invalid(
            k_key,
            format!(
                "skew (data[1]) is {}; only matrices without skew are supported",
                k[1]
            ),
        ));
    }
    if k[6..] != [0.0, 0.0, 1.0] || k[3] != 0.0 {
        return Err(invalid(
            k_key,
            format!(
                "not a pinhole camera matrix: data[3] and data[6..9] are {}, [{}, {}, {}], \
                 expected 0, [0, 0, 1]",
                k[3], k[6], k[7], k[8]
            ),
        ));
    }
    let (d_key, distortion) = distortion;
    all_finite(d_key, &distortion)?;
    Ok(Calibration {
        format,
        camera_name,
        width,
        height,
        fx,
        fy,
        cx,
        cy,
        distortion_model,
        distortion,
    })
}

impl Calibration {
    /// The pinhole intrinsics for frames of `width`×`height` pixels, the size the camera
    /// publishes: the calibration's scaled by `width / self.width` in x and `height /
    /// self.height` in y (fx·W/w, cx·W/w, and the same for y), as ROS's `image_proc` resize
    /// scales a `camera_info`. Frames of another aspect ratio than the calibration's are assumed
    /// stretched to it, not cropped.
    ///
    /// Distortion is not part of them: it is read and reported, but frames are not undistorted
    /// (they are used as they come).
    pub fn intrinsics_at(&self, width: u32, height: u32) -> Intrinsics {
        let (sx, sy) = (
            f64::from(width) / f64::from(self.width),
            f64::from(height) / f64::from(self.height),
        );
        Intrinsics {
            fx: (self.fx * sx) as f32,
            fy: (self.fy * sy) as f32,
            cx: (self.cx * sx) as f32,
            cy: (self.cy * sy) as f32,
        }
    }

    /// The calibration as a ROS `camera_info` YAML file: identity rectification, projection
    /// `[K | 0]`. [`parse`] reads it back to an equal calibration (with format [`CalibFormat::Ros`]);
    /// every number is written so that it reads back to the same `f64`, and floats always have
    /// a decimal point (PyYAML, which ROS's Python tools use, reads `1e-7` as a string).
    pub fn to_ros_yaml(&self) -> String {
        let list = |values: &[f64]| {
            let items: Vec<String> = values.iter().map(|&v| yaml_f64(v)).collect();
            format!("[{}]", items.join(", "))
        };
        let matrix = |name: &str, rows: usize, cols: usize, values: &[f64]| {
            format!(
                "{name}:\n  rows: {rows}\n  cols: {cols}\n  data: {}\n",
                list(values)
            )
        };
        let (fx, fy, cx, cy) = (self.fx, self.fy, self.cx, self.cy);
        let mut out = format!(
            "image_width: {}\nimage_height: {}\n",
            self.width, self.height
        );
        if let Some(name) = &self.camera_name {
            out += &format!("camera_name: {}\n", yaml_string(name));
        }
        out += &matrix(
            "camera_matrix",
            3,
            3,
            &[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        );
        out += &format!(
            "distortion_model: {}\n",
            yaml_string(&self.distortion_model)
        );
        out += &matrix(
            "distortion_coefficients",
            1,
            self.distortion.len(),
            &self.distortion,
        );
        out += &matrix(
            "rectification_matrix",
            3,
            3,
            &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        );
        out += &matrix(
            "projection_matrix",
            3,
            4,
            &[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        );
        out
    }
}

/// A node without its tag (`!opencv-matrix`; `!!opencv-matrix` has none left after loading).
fn untag<'a, 'i>(node: &'a Yaml<'i>) -> &'a Yaml<'i> {
    match node {
        Yaml::Tagged(_, inner) => untag(inner),
        other => other,
    }
}

/// The first of `names` the mapping has, with its value.
fn find<'a, 'i>(
    root: &'a Yaml<'i>,
    names: &[&'static str],
) -> Option<(&'static str, &'a Yaml<'i>)> {
    names
        .iter()
        .find_map(|&name| root.as_mapping_get(name).map(|node| (name, untag(node))))
}

/// A value as the user wrote it, for messages.
fn shown(node: &Yaml) -> String {
    match untag(node) {
        Yaml::Value(Scalar::String(s)) => format!("{s:?}"),
        Yaml::Value(Scalar::Integer(i)) => i.to_string(),
        Yaml::Value(Scalar::FloatingPoint(f)) => f.to_string(),
        Yaml::Value(Scalar::Boolean(b)) => b.to_string(),
        Yaml::Value(Scalar::Null) => "empty".into(),
        Yaml::Sequence(_) => "a list".into(),
        Yaml::Mapping(_) => "a mapping".into(),
        _ => "not a value".into(),
    }
}

fn scalar_string<'a>(node: &'a Yaml) -> Option<&'a str> {
    untag(node).as_str()
}

/// An optional name: a string, or a number written bare (`camera_name: 42`), as text.
fn optional_string(root: &Yaml, key: &str) -> Result<Option<String>, CalibError> {
    let Some(node) = root.as_mapping_get(key).map(untag) else {
        return Ok(None);
    };
    match node {
        Yaml::Value(Scalar::String(s)) => Ok(Some(s.to_string())),
        Yaml::Value(Scalar::Integer(i)) => Ok(Some(i.to_string())),
        Yaml::Value(Scalar::FloatingPoint(f)) => Ok(Some(f.to_string())),
        other => Err(invalid(key, format!("{} is not a name", shown(other)))),
    }
}

/// A number: an integer or a float (`.nan` and `.inf` included; they are refused later, by
/// key).
fn number(node: &Yaml) -> Option<f64> {
    match untag(node) {
        Yaml::Value(Scalar::Integer(i)) => Some(*i as f64),
        Yaml::Value(Scalar::FloatingPoint(f)) => Some(f.into_inner()),
        _ => None,
    }
}

/// A whole number of at least 0 (a matrix's `rows`, `cols`).
fn count(node: &Yaml) -> Option<u64> {
    match untag(node) {
        Yaml::Value(Scalar::Integer(i)) => u64::try_from(*i).ok(),
        _ => None,
    }
}

/// `image_width` or `image_height`: a whole number of pixels, 1 to [`MAX_SIDE`].
fn image_side(root: &Yaml, key: &str) -> Result<u32, CalibError> {
    let node = root.as_mapping_get(key).ok_or_else(|| missing(key))?;
    let Yaml::Value(Scalar::Integer(side)) = untag(node) else {
        return Err(invalid(
            key,
            format!("{} is not a whole number of pixels", shown(node)),
        ));
    };
    check_side(key, *side)
}

fn check_side(key: &str, side: i64) -> Result<u32, CalibError> {
    match u32::try_from(side) {
        Ok(side @ 1..=MAX_SIDE) => Ok(side),
        _ => Err(invalid(
            key,
            format!("{side} pixels; an image side must be 1 to {MAX_SIDE}"),
        )),
    }
}

/// A focal length: finite and positive.
fn focal_length(key: &str, name: &str, f: f64) -> Result<(), CalibError> {
    if f.is_finite() && f > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("{name} is {f}; a focal length must be finite and positive"),
        ))
    }
}

/// A principal point coordinate: finite and in the image, 0 to `side` pixels.
fn principal_point(
    key: &str,
    name: &str,
    c: f64,
    side: u32,
    along: &str,
) -> Result<(), CalibError> {
    if !c.is_finite() {
        Err(invalid(key, format!("{name} is {c}, not a finite number")))
    } else if (0.0..=f64::from(side)).contains(&c) {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("{name} is {c}, outside the image (0 to {side} pixels {along})"),
        ))
    }
}

fn all_finite(key: &str, values: &[f64]) -> Result<(), CalibError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(invalid(
            key,
            format!("data[{i}] is {}, not a finite number", values[i]),
        )),
    }
}

/// A matrix `{rows, cols, data}` (ROS's, or OpenCV's `!!opencv-matrix` with its `dt` too), row
/// major, of the shape `want` where given. Its values are numbers, not yet checked finite.
fn matrix(node: &Yaml, key: &str, want: Option<(u64, u64)>) -> Result<Vec<f64>, CalibError> {
    let node = untag(node);
    if !node.is_mapping() {
        return Err(invalid(
            key,
            format!(
                "{} is not a matrix (a mapping with rows, cols and data)",
                shown(node)
            ),
        ));
    }
    let field = |name: &str| {
        node.as_mapping_get(name)
            .ok_or_else(|| missing(format!("{key}.{name}")))
    };
    let dim = |name: &str| -> Result<u64, CalibError> {
        let value = field(name)?;
        count(value).ok_or_else(|| {
            invalid(
                key,
                format!("{name} is {}, not a whole number", shown(value)),
            )
        })
    };
    let (rows, cols) = (dim("rows")?, dim("cols")?);
    if let Some((want_rows, want_cols)) = want {
        if (rows, cols) != (want_rows, want_cols) {
            return Err(invalid(
                key,
                format!("{rows}×{cols}, it must be {want_rows}×{want_cols}"),
            ));
        }
    }
    let data = field("data")?;
    let Some(items) = untag(data).as_sequence() else {
        return Err(invalid(
            key,
            format!("data is {}, not a list of numbers", shown(data)),
        ));
    };
    let values = items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            number(item)
                .ok_or_else(|| invalid(key, format!("data[{i}] is {}, not a number", shown(item))))
        })
        .collect::<Result<Vec<f64>, _>>()?;
    check_len(key, rows, cols, values.len())?;
    Ok(values)
}

/// The data of a `rows`×`cols` matrix has `rows · cols` values.
fn check_len(key: &str, rows: u64, cols: u64, len: usize) -> Result<(), CalibError> {
    let needs = rows.checked_mul(cols);
    if needs == Some(len as u64) {
        Ok(())
    } else {
        let needs = needs.map_or_else(|| "more".to_string(), |n| n.to_string());
        Err(invalid(
            key,
            format!("data has {len} values, a {rows}×{cols} matrix needs {needs}"),
        ))
    }
}

/// A vector: a matrix of one row or one column (OpenCV writes distortion as 5×1, ROS as 1×5).
fn vector(node: &Yaml, key: &str) -> Result<Vec<f64>, CalibError> {
    let values = matrix(node, key, None)?;
    let (rows, cols) = (
        untag(node).as_mapping_get("rows").and_then(count),
        untag(node).as_mapping_get("cols").and_then(count),
    );
    match (rows, cols) {
        (Some(r), Some(c)) if r <= 1 || c <= 1 => Ok(values),
        (r, c) => Err(invalid(
            key,
            format!(
                "{}×{}, it must be one row or one column",
                r.unwrap_or(0),
                c.unwrap_or(0)
            ),
        )),
    }
}

/// `v` as YAML that reads back to the same `f64` (Rust's shortest round-trip digits), always
/// with a decimal point and a signed exponent (`1.0e-7`), as YAML 1.1 readers need for a float.
fn yaml_f64(v: f64) -> String {
    let s = format!("{v:?}");
    match s.split_once('e') {
        None => s,
        Some((mantissa, exp)) => {
            let dot = if mantissa.contains('.') { "" } else { ".0" };
            let sign = if exp.starts_with('-') { "" } else { "+" };
            format!("{mantissa}{dot}e{sign}{exp}")
        }
    }
}

/// `s` as a YAML scalar that reads back as the same string: bare when it is a plain name, else
/// double-quoted with escapes.
fn yaml_string(s: &str) -> String {
    let plain = s
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-./".contains(c))
        && !matches!(
            s.to_ascii_lowercase().as_str(),
            "true" | "false" | "null" | "yes" | "no" | "on" | "off" | "y" | "n"
        );
    if plain {
        return s.to_string();
    }
    let mut out = String::from('"');
    for c in s.chars() {
        match c {
            '"' => out += "\\\"",
            '\\' => out += "\\\\",
            c if c.is_control() => out += &format!("\\u{:04x}", c as u32),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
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
}
