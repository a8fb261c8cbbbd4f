//! The recorded streams as plain Rust values, independent of shared memory.
//!
//! Owned values (`Vec`, `String`) where the `ipc-types` payloads have fixed capacity; the recorder
//! converts at its edge (`convert`). The fixed-size parts (frame metadata, tensor shape, the grasp)
//! are the same types as in shared memory. Times are nanoseconds: the capture time on the Unix
//! epoch (what Foxglove shows), the per-stage stamps on one monotonic clock.

use serde::{Deserialize, Serialize};

/// What the camera saw, a tensor's shape and the camera's intrinsics: the shared-memory types
/// themselves (plain `Copy` values that serialise as they are).
pub use sketchgrasp_ipc_types::{FrameMeta, Intrinsics, TensorMeta};

/// The header every message carries (DESIGN §2, `ipc_types::Header` field for field): which frame
/// and query it belongs to, when the frame was captured, one stamp triple per stage, what the camera
/// saw, the tensor shape and the query's category.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub seq: u64,
    pub query_id: u64,
    /// Capture time of the frame, ns since the Unix epoch.
    pub capture_time_unix_ns: u64,
    /// One entry per pipeline stage, in stage order; zeros for stages not passed.
    pub stamps: Vec<StageStamp>,
    pub frame: FrameMeta,
    pub tensor: TensorMeta,
    #[serde(default)]
    pub category: String,
}

/// When one stage received its input, finished computing and published its output (monotonic ns).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageStamp {
    pub stage: String,
    pub received_ns: u64,
    pub computed_ns: u64,
    pub published_ns: u64,
}

/// One RGB-D frame as the camera publishes it: row-major, RGB8 colour and u16 depth in millimetres.
/// Size and intrinsics are in `header.frame`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraFrame {
    pub header: Header,
    /// `height × width × 3` bytes.
    pub rgb: Vec<u8>,
    /// `height × width` millimetres, 0 = no reading.
    pub depth_mm: Vec<u16>,
}

/// A sketch query: strokes in drawing order, each a polyline of `[x, y]`, y pointing down.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SketchQuery {
    pub header: Header,
    pub strokes: Vec<Vec<[f32; 2]>>,
    /// The category, when the source names one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub word: Option<String>,
}

/// One detected grasp rectangle: the one definition every crate shares (centre, opening `w`, jaw
/// size `h`, `theta_deg ∈ [0, 180)` counter-clockwise on screen).
pub use sketchgrasp_grasp::Grasp;

/// A planned grasp for the robot (`ipc_types::GraspCommand`): base frame, metres, quaternion xyzw.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GraspCommand {
    pub header: Header,
    pub valid: bool,
    pub position_base_m: [f64; 3],
    pub orientation_base_xyzw: [f64; 4],
    pub pre_grasp_base_m: [f64; 3],
    pub approach_base: [f64; 3],
    pub width_m: f64,
    pub grasp: Grasp,
}

/// How a grasp attempt ended (`ipc_types::GraspOutcome`); `status` is an `outcome_status` value.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GraspOutcome {
    pub header: Header,
    pub status: u32,
    pub grasp: Option<Grasp>,
    pub width_m: f32,
    pub grasped_category: String,
    /// Where the grasp depth came from, an `ipc_types::depth_source` value (0 the frame's depth,
    /// 1 the table plane); recordings from before the field read as 0.
    #[serde(default)]
    pub depth_source: u32,
}

/// The detector's ranked top-k grasps for one frame and query.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Detections {
    pub header: Header,
    pub grasps: Vec<Grasp>,
}

/// Element type of a recorded tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    F32,
    U8,
    U16,
}

impl DType {
    pub fn size(self) -> usize {
        match self {
            DType::F32 => 4,
            DType::U8 => 1,
            DType::U16 => 2,
        }
    }
}

/// A dense tensor (features, activations), little-endian, row-major in `layout` order.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub header: Header,
    pub dtype: DType,
    pub shape: Vec<u32>,
    /// Axis names in memory order, outermost first, e.g. `"NHWC"`.
    pub layout: String,
    pub data: Vec<u8>,
}

/// Log severity, as `foxglove.Log` numbers it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogLevel {
    Debug,
    Info,
    Warning,
    Error,
    Fatal,
}

/// One log line from a process.
#[derive(Clone, Debug, PartialEq)]
pub struct LogLine {
    pub time_ns: u64,
    pub level: LogLevel,
    pub name: String,
    pub message: String,
    pub file: String,
    pub line: u32,
}
