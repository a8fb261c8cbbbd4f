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

use saphyr::{LoadableYamlNode, Yaml};
use sketchgrasp_ipc_types::Intrinsics;

mod yaml;
use yaml::*;
#[cfg(test)]
mod tests;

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
