//! What each stream looks like inside an MCAP file: topic names, schemas, and the encoders and
//! decoders between [`crate::model`] values and message bytes.
//!
//! Images, calibration, grasp overlays and logs use the Foxglove well-known protobuf schemas (their
//! descriptor sets come from the `foxglove` crate), so the files open in Foxglove as they are. What
//! Foxglove has no schema for (the message header with its latency stamps, sketch queries, the exact
//! grasp values, tensors) is JSON with a JSON Schema of ours: self-describing, and readable by any
//! MCAP tool. Floats go through JSON as shortest round-trip text, so `f32` values come back bit for
//! bit; tensor bytes are base64 (`contentEncoding: base64`, which Foxglove understands).
//!
//! Topic layout, one service to one or more topics (the service name with a leading `/`):
//!
//! | service | topic | schema |
//! |---|---|---|
//! | `camera/frame` | `/camera/frame/color` | `foxglove.RawImage` (`rgb8`) |
//! | | `/camera/frame/depth` | `foxglove.RawImage` (`16UC1`, mm) |
//! | | `/camera/frame/calibration` | `foxglove.CameraCalibration` |
//! | | `/camera/frame/header` | `sketchgrasp.Header` (seq, query, stamps) |
//! | `sketch/query` | `/sketch/query` | `sketchgrasp.SketchQuery` |
//! | `grasp/detections` | `/grasp/detections` | `foxglove.ImageAnnotations` |
//! | | `/grasp/detections/grasps` | `sketchgrasp.Detections` |
//! | `sketch/features`, `image/features` | the service name | `sketchgrasp.Tensor` (optional) |
//! | `grasp/command` | `/grasp/command` | `sketchgrasp.GraspCommand` |
//! | `grasp/outcome` | `/grasp/outcome` | `sketchgrasp.GraspOutcome` |
//! | logs | `/log` | `foxglove.Log` |
//!
//! The parts of one camera frame share its capture time as their Foxglove `timestamp`, and the
//! annotations of a detection carry the capture time of the image they were computed on, so
//! Foxglove overlays them on exactly that image.

mod decode;
mod defs;
mod encode;

pub use decode::{
    decode_annotations, decode_command, decode_detections, decode_frame, decode_log,
    decode_outcome, decode_query, decode_tensor, FrameParts,
};
pub use defs::{SchemaDef, SchemaKind};
pub use encode::{
    encode_command, encode_detections, encode_frame, encode_log, encode_outcome, encode_query,
    encode_tensor,
};

use foxglove::messages as fg;
use serde::{Deserialize, Serialize};

use crate::model::{DType, Header};

/// The MCAP profile of every sketchgrasp recording; readers refuse files of other profiles.
pub const PROFILE: &str = "sketchgrasp";

pub const SERVICE_CAMERA_FRAME: &str = "camera/frame";
pub const SERVICE_SKETCH_QUERY: &str = "sketch/query";
pub const SERVICE_SKETCH_FEATURES: &str = "sketch/features";
pub const SERVICE_IMAGE_FEATURES: &str = "image/features";
pub const SERVICE_DETECTIONS: &str = "grasp/detections";
pub const SERVICE_COMMAND: &str = "grasp/command";
pub const SERVICE_OUTCOME: &str = "grasp/outcome";
pub const SERVICE_LOG: &str = "log";

pub const TOPIC_COLOR: &str = "/camera/frame/color";
pub const TOPIC_DEPTH: &str = "/camera/frame/depth";
pub const TOPIC_CALIBRATION: &str = "/camera/frame/calibration";
pub const TOPIC_FRAME_HEADER: &str = "/camera/frame/header";
pub const TOPIC_SKETCH_QUERY: &str = "/sketch/query";
pub const TOPIC_SKETCH_FEATURES: &str = "/sketch/features";
pub const TOPIC_IMAGE_FEATURES: &str = "/image/features";
pub const TOPIC_ANNOTATIONS: &str = "/grasp/detections";
pub const TOPIC_DETECTIONS: &str = "/grasp/detections/grasps";
pub const TOPIC_COMMAND: &str = "/grasp/command";
pub const TOPIC_OUTCOME: &str = "/grasp/outcome";
pub const TOPIC_LOG: &str = "/log";

/// Channel metadata keys: which service a topic came from and which part of its message it holds,
/// so a replayer can put a camera frame back together from its topics.
pub const META_SERVICE: &str = "service";
pub const META_PART: &str = "part";

/// The coordinate frame of the camera in Foxglove (`frame_id`).
pub const CAMERA_FRAME_ID: &str = "camera";

/// One message ready for the writer: where it goes, what it is, and its bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct Encoded {
    pub topic: &'static str,
    pub service: &'static str,
    pub part: &'static str,
    pub schema: SchemaKind,
    pub data: Vec<u8>,
}

/// Errors turning recorded bytes back into values, naming the topic.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("topic {topic}: not a valid protobuf {schema} message: {source}")]
    Protobuf {
        topic: String,
        schema: &'static str,
        source: prost_decode::DecodeError,
    },
    #[error("topic {topic}: not a valid {schema} JSON message: {source}")]
    Json {
        topic: String,
        schema: &'static str,
        source: serde_json::Error,
    },
    #[error("topic {topic}: {what}")]
    Invalid { topic: String, what: String },
}

/// The decode error type of the foxglove messages, named without depending on prost directly.
pub mod prost_decode {
    pub type DecodeError = <foxglove::messages::RawImage as foxglove::Decode>::Error;
}

// The wire helpers below are shared by the encoders and the decoders.

fn timestamp(ns: u64) -> fg::Timestamp {
    // Seconds past 2106 do not fit foxglove's u32; saturate rather than wrap.
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    fg::Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

fn timestamp_ns(ts: Option<fg::Timestamp>) -> u64 {
    ts.map_or(0, |t| t.total_nanos())
}

#[derive(Serialize, Deserialize)]
struct TensorJson {
    header: Header,
    dtype: DType,
    shape: Vec<u32>,
    layout: String,
    data: String,
}

/// Pretty name of a schema for messages; also what `sketchgrasp info` shows.
pub fn known_schema_of_topic(topic: &str) -> Option<SchemaKind> {
    Some(match topic {
        TOPIC_COLOR | TOPIC_DEPTH => SchemaKind::RawImage,
        TOPIC_CALIBRATION => SchemaKind::CameraCalibration,
        TOPIC_FRAME_HEADER => SchemaKind::Header,
        TOPIC_SKETCH_QUERY => SchemaKind::SketchQuery,
        TOPIC_ANNOTATIONS => SchemaKind::ImageAnnotations,
        TOPIC_DETECTIONS => SchemaKind::Detections,
        TOPIC_SKETCH_FEATURES | TOPIC_IMAGE_FEATURES => SchemaKind::Tensor,
        TOPIC_COMMAND => SchemaKind::GraspCommand,
        TOPIC_OUTCOME => SchemaKind::GraspOutcome,
        TOPIC_LOG => SchemaKind::Log,
        crate::stats::TOPIC_LATENCY => SchemaKind::Latency,
        crate::stats::TOPIC_PROCESSES => SchemaKind::Processes,
        _ => return None,
    })
}
