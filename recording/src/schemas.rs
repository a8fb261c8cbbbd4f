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

use std::borrow::Cow;

use foxglove::messages as fg;
use foxglove::{Decode, Encode};
use serde::{Deserialize, Serialize};

use crate::base64;
use crate::model::{
    CameraFrame, DType, Detections, GraspCommand, GraspOutcome, Header, Intrinsics, LogLevel,
    LogLine, SketchQuery, Tensor,
};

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

/// Every schema a sketchgrasp recording uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SchemaKind {
    RawImage,
    CameraCalibration,
    ImageAnnotations,
    Log,
    Header,
    SketchQuery,
    Detections,
    Tensor,
    GraspCommand,
    GraspOutcome,
    /// `/sketchgrasp/latency` ([`crate::stats`]).
    Latency,
    /// `/sketchgrasp/processes` ([`crate::stats`]).
    Processes,
}

/// A schema record as it goes into the file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SchemaDef {
    pub name: String,
    /// Schema encoding: `protobuf` (a FileDescriptorSet) or `jsonschema`.
    pub encoding: String,
    /// The channels' message encoding: `protobuf` or `json`.
    pub message_encoding: String,
    pub data: Cow<'static, [u8]>,
}

fn foxglove_schema<T: Encode>() -> SchemaDef {
    // The foxglove crate returns `Some` for every well-known type; an empty schema would still be a
    // valid (if unhelpful) file, so there is nothing to fail on here.
    let schema = T::get_schema().unwrap_or_else(|| foxglove::Schema::new("", "", Vec::new()));
    SchemaDef {
        name: schema.name,
        encoding: schema.encoding,
        message_encoding: T::get_message_encoding(),
        data: schema.data,
    }
}

fn json_schema(name: &str, schema: serde_json::Value) -> SchemaDef {
    SchemaDef {
        name: name.to_string(),
        encoding: "jsonschema".to_string(),
        message_encoding: "json".to_string(),
        data: Cow::Owned(schema.to_string().into_bytes()),
    }
}

fn header_json_schema() -> serde_json::Value {
    let uint = serde_json::json!({"type": "integer", "minimum": 0});
    serde_json::json!({
        "type": "object",
        "description": "Message header: frame sequence number, query id, capture time (ns since the Unix epoch), per-stage CLOCK_MONOTONIC stamps (ns, 0 = stage not passed), frame and tensor metadata",
        "properties": {
            "seq": uint,
            "query_id": uint,
            "capture_time_unix_ns": uint,
            "stamps": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "stage": {"type": "string"},
                        "received_ns": uint,
                        "computed_ns": uint,
                        "published_ns": uint
                    },
                    "required": ["stage", "received_ns", "computed_ns", "published_ns"]
                }
            },
            "frame": {
                "type": "object",
                "properties": {
                    "width": uint, "height": uint,
                    "intrinsics": {"type": "object", "properties": {
                        "fx": {"type": "number"}, "fy": {"type": "number"},
                        "cx": {"type": "number"}, "cy": {"type": "number"}
                    }},
                    "source": uint, "has_depth": uint, "scene_seed": uint,
                    "scene_width": uint, "scene_height": uint
                }
            },
            "tensor": {
                "type": "object",
                "properties": {"height": uint, "width": uint, "channels": uint, "stride": uint}
            },
            "category": {"type": "string"}
        },
        "required": ["seq", "query_id", "capture_time_unix_ns", "stamps", "frame", "tensor"]
    })
}

fn grasp_json_schema() -> serde_json::Value {
    serde_json::json!({
        "type": "object",
        "description": "Grasp rectangle: centre (x, y) px, opening w px, jaw size h px, theta_deg in [0, 180) counter-clockwise on screen, score",
        "properties": {
            "x": {"type": "number"}, "y": {"type": "number"},
            "w": {"type": "number"}, "h": {"type": "number"},
            "theta_deg": {"type": "number"}, "score": {"type": "number"}
        },
        "required": ["x", "y", "w", "h", "theta_deg", "score"]
    })
}

impl SchemaKind {
    pub fn def(self) -> SchemaDef {
        match self {
            SchemaKind::RawImage => foxglove_schema::<fg::RawImage>(),
            SchemaKind::CameraCalibration => foxglove_schema::<fg::CameraCalibration>(),
            SchemaKind::ImageAnnotations => foxglove_schema::<fg::ImageAnnotations>(),
            SchemaKind::Log => foxglove_schema::<fg::Log>(),
            SchemaKind::Header => json_schema("sketchgrasp.Header", header_json_schema()),
            SchemaKind::SketchQuery => json_schema(
                "sketchgrasp.SketchQuery",
                serde_json::json!({
                    "type": "object",
                    "description": "A freehand sketch query: strokes in drawing order, each a polyline of [x, y] points, y down",
                    "properties": {
                        "header": header_json_schema(),
                        "strokes": {
                            "type": "array",
                            "items": {"type": "array", "items": {
                                "type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2
                            }}
                        },
                        "word": {"type": "string"}
                    },
                    "required": ["header", "strokes"]
                }),
            ),
            SchemaKind::Detections => json_schema(
                "sketchgrasp.Detections",
                serde_json::json!({
                    "type": "object",
                    "description": "The detector's ranked grasp rectangles for one frame, best first",
                    "properties": {
                        "header": header_json_schema(),
                        "grasps": {"type": "array", "items": grasp_json_schema()}
                    },
                    "required": ["header", "grasps"]
                }),
            ),
            SchemaKind::GraspCommand => json_schema(
                "sketchgrasp.GraspCommand",
                serde_json::json!({
                    "type": "object",
                    "description": "A grasp pose for the robot in the base frame: metres, unit quaternion xyzw; the tool's z along the approach, x along the closing axis",
                    "properties": {
                        "header": header_json_schema(),
                        "valid": {"type": "boolean"},
                        "position_base_m": {"type": "array", "items": {"type": "number"}},
                        "orientation_base_xyzw": {"type": "array", "items": {"type": "number"}},
                        "pre_grasp_base_m": {"type": "array", "items": {"type": "number"}},
                        "approach_base": {"type": "array", "items": {"type": "number"}},
                        "width_m": {"type": "number"},
                        "grasp": grasp_json_schema()
                    },
                    "required": ["header", "valid", "grasp"]
                }),
            ),
            SchemaKind::GraspOutcome => json_schema(
                "sketchgrasp.GraspOutcome",
                serde_json::json!({
                    "type": "object",
                    "description": "How a grasp attempt ended: status 1 hit, 2 miss, 3 no grasp, 4 rejected, 5 unjudged",
                    "properties": {
                        "header": header_json_schema(),
                        "status": {"type": "integer"},
                        "grasp": {"oneOf": [grasp_json_schema(), {"type": "null"}]},
                        "width_m": {"type": "number"},
                        "grasped_category": {"type": "string"}
                    },
                    "required": ["header", "status"]
                }),
            ),
            SchemaKind::Latency => {
                json_schema("sketchgrasp.FrameLatency", crate::stats::latency_schema())
            }
            SchemaKind::Processes => {
                json_schema("sketchgrasp.Processes", crate::stats::processes_schema())
            }
            SchemaKind::Tensor => json_schema(
                "sketchgrasp.Tensor",
                serde_json::json!({
                    "type": "object",
                    "description": "A dense little-endian tensor; layout names the axes in memory order, outermost first",
                    "properties": {
                        "header": header_json_schema(),
                        "dtype": {"type": "string", "enum": ["f32", "u8", "u16"]},
                        "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
                        "layout": {"type": "string"},
                        "data": {"type": "string", "contentEncoding": "base64"}
                    },
                    "required": ["header", "dtype", "shape", "layout", "data"]
                }),
            ),
        }
    }
}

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

fn timestamp(ns: u64) -> fg::Timestamp {
    // Seconds past 2106 do not fit foxglove's u32; saturate rather than wrap.
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    fg::Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

fn timestamp_ns(ts: Option<fg::Timestamp>) -> u64 {
    ts.map_or(0, |t| t.total_nanos())
}

fn encode_protobuf<T: Encode>(msg: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(64));
    // A Vec grows as needed, so prost's only failure (insufficient capacity) cannot happen.
    let _ = msg.encode(&mut buf);
    buf
}

fn encode_json<T: Serialize>(msg: &T) -> Vec<u8> {
    // Our types are plain data (no maps with non-string keys), which serde_json always serialises.
    serde_json::to_vec(msg).unwrap_or_default()
}

/// The four messages of one camera frame: colour, depth, calibration, header (in that order; the
/// header comes last so a reader knows the frame is complete).
pub fn encode_frame(frame: &CameraFrame) -> [Encoded; 4] {
    let meta = frame.header.frame;
    let ts = Some(timestamp(frame.header.capture_time_unix_ns));
    let color = fg::RawImage {
        timestamp: ts,
        frame_id: CAMERA_FRAME_ID.to_string(),
        width: meta.width,
        height: meta.height,
        encoding: "rgb8".to_string(),
        step: meta.width * 3,
        data: foxglove::bytes::Bytes::copy_from_slice(&frame.rgb),
    };
    let mut depth_bytes = Vec::with_capacity(frame.depth_mm.len() * 2);
    for d in &frame.depth_mm {
        depth_bytes.extend_from_slice(&d.to_le_bytes());
    }
    let depth = fg::RawImage {
        timestamp: ts,
        frame_id: CAMERA_FRAME_ID.to_string(),
        width: meta.width,
        height: meta.height,
        encoding: "16UC1".to_string(),
        step: meta.width * 2,
        data: depth_bytes.into(),
    };
    let Intrinsics { fx, fy, cx, cy } = meta.intrinsics;
    let (fx, fy, cx, cy) = (f64::from(fx), f64::from(fy), f64::from(cx), f64::from(cy));
    let calibration = fg::CameraCalibration {
        timestamp: ts,
        frame_id: CAMERA_FRAME_ID.to_string(),
        width: meta.width,
        height: meta.height,
        distortion_model: "plumb_bob".to_string(),
        d: vec![0.0; 5],
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    };
    let part = |topic, part, schema, data| Encoded {
        topic,
        service: SERVICE_CAMERA_FRAME,
        part,
        schema,
        data,
    };
    [
        part(
            TOPIC_COLOR,
            "color",
            SchemaKind::RawImage,
            encode_protobuf(&color),
        ),
        part(
            TOPIC_DEPTH,
            "depth",
            SchemaKind::RawImage,
            encode_protobuf(&depth),
        ),
        part(
            TOPIC_CALIBRATION,
            "calibration",
            SchemaKind::CameraCalibration,
            encode_protobuf(&calibration),
        ),
        part(
            TOPIC_FRAME_HEADER,
            "header",
            SchemaKind::Header,
            encode_json(&frame.header),
        ),
    ]
}

pub fn encode_query(query: &SketchQuery) -> Encoded {
    Encoded {
        topic: TOPIC_SKETCH_QUERY,
        service: SERVICE_SKETCH_QUERY,
        part: "query",
        schema: SchemaKind::SketchQuery,
        data: encode_json(query),
    }
}

/// Outline colours by rank: the best grasp green, the rest fading from yellow.
fn rank_color(rank: usize) -> fg::Color {
    if rank == 0 {
        fg::Color {
            r: 0.1,
            g: 0.9,
            b: 0.2,
            a: 1.0,
        }
    } else {
        fg::Color {
            r: 1.0,
            g: 0.8,
            b: 0.1,
            a: (1.0 - 0.08 * rank as f64).max(0.3),
        }
    }
}

/// The detections twice: as a Foxglove overlay (one LINE_LOOP rectangle and one score label per
/// grasp, all stamped with the image's capture time) and as exact values for replay checks.
pub fn encode_detections(det: &Detections) -> [Encoded; 2] {
    let ts = Some(timestamp(det.header.capture_time_unix_ns));
    let mut points = Vec::with_capacity(det.grasps.len());
    let mut texts = Vec::with_capacity(det.grasps.len());
    for (rank, g) in det.grasps.iter().enumerate() {
        let corners = g.corners();
        points.push(fg::PointsAnnotation {
            timestamp: ts,
            r#type: fg::points_annotation::Type::LineLoop as i32,
            points: corners
                .iter()
                .map(|c| fg::Point2 {
                    x: f64::from(c[0]),
                    y: f64::from(c[1]),
                })
                .collect(),
            outline_color: Some(rank_color(rank)),
            outline_colors: Vec::new(),
            fill_color: None,
            thickness: if rank == 0 { 3.0 } else { 1.5 },
            metadata: Vec::new(),
        });
        texts.push(fg::TextAnnotation {
            timestamp: ts,
            position: Some(fg::Point2 {
                x: f64::from(corners[0][0]),
                y: f64::from(corners[0][1]),
            }),
            text: format!("#{} {:.2}", rank + 1, g.score),
            font_size: 12.0,
            text_color: Some(rank_color(rank)),
            background_color: Some(fg::Color {
                r: 0.0,
                g: 0.0,
                b: 0.0,
                a: 0.6,
            }),
            metadata: Vec::new(),
        });
    }
    let annotations = fg::ImageAnnotations {
        timestamp: ts,
        circles: Vec::new(),
        points,
        texts,
        metadata: Vec::new(),
    };
    [
        Encoded {
            topic: TOPIC_ANNOTATIONS,
            service: SERVICE_DETECTIONS,
            part: "annotations",
            schema: SchemaKind::ImageAnnotations,
            data: encode_protobuf(&annotations),
        },
        Encoded {
            topic: TOPIC_DETECTIONS,
            service: SERVICE_DETECTIONS,
            part: "grasps",
            schema: SchemaKind::Detections,
            data: encode_json(det),
        },
    ]
}

pub fn encode_command(cmd: &GraspCommand) -> Encoded {
    Encoded {
        topic: TOPIC_COMMAND,
        service: SERVICE_COMMAND,
        part: "command",
        schema: SchemaKind::GraspCommand,
        data: encode_json(cmd),
    }
}

pub fn encode_outcome(outcome: &GraspOutcome) -> Encoded {
    Encoded {
        topic: TOPIC_OUTCOME,
        service: SERVICE_OUTCOME,
        part: "outcome",
        schema: SchemaKind::GraspOutcome,
        data: encode_json(outcome),
    }
}

#[derive(Serialize, Deserialize)]
struct TensorJson {
    header: Header,
    dtype: DType,
    shape: Vec<u32>,
    layout: String,
    data: String,
}

/// A tensor on the topic of the service that produced it (`sketch/features`, `image/features`).
pub fn encode_tensor(topic: &'static str, service: &'static str, tensor: &Tensor) -> Encoded {
    let json = TensorJson {
        header: tensor.header.clone(),
        dtype: tensor.dtype,
        shape: tensor.shape.clone(),
        layout: tensor.layout.clone(),
        data: base64::encode(&tensor.data),
    };
    Encoded {
        topic,
        service,
        part: "tensor",
        schema: SchemaKind::Tensor,
        data: encode_json(&json),
    }
}

pub fn encode_log(line: &LogLine) -> Encoded {
    let level = match line.level {
        LogLevel::Debug => fg::log::Level::Debug,
        LogLevel::Info => fg::log::Level::Info,
        LogLevel::Warning => fg::log::Level::Warning,
        LogLevel::Error => fg::log::Level::Error,
        LogLevel::Fatal => fg::log::Level::Fatal,
    };
    let log = fg::Log {
        timestamp: Some(timestamp(line.time_ns)),
        level: level as i32,
        message: line.message.clone(),
        name: line.name.clone(),
        file: line.file.clone(),
        line: line.line,
    };
    Encoded {
        topic: TOPIC_LOG,
        service: SERVICE_LOG,
        part: "log",
        schema: SchemaKind::Log,
        data: encode_protobuf(&log),
    }
}

fn protobuf<T: Decode<Error = prost_decode::DecodeError>>(
    topic: &str,
    schema: &'static str,
    data: &[u8],
) -> Result<T, DecodeError> {
    T::decode(data).map_err(|source| DecodeError::Protobuf {
        topic: topic.to_string(),
        schema,
        source,
    })
}

fn json<'a, T: Deserialize<'a>>(
    topic: &str,
    schema: &'static str,
    data: &'a [u8],
) -> Result<T, DecodeError> {
    serde_json::from_slice(data).map_err(|source| DecodeError::Json {
        topic: topic.to_string(),
        schema,
        source,
    })
}

fn invalid(topic: &str, what: String) -> DecodeError {
    DecodeError::Invalid {
        topic: topic.to_string(),
        what,
    }
}

/// The parts of a camera frame as recorded, in any order; [`decode_frame`] checks they agree.
pub struct FrameParts<'a> {
    pub color: &'a [u8],
    pub depth: &'a [u8],
    pub calibration: &'a [u8],
    pub header: &'a [u8],
}

/// Puts a camera frame back together from its four topics.
pub fn decode_frame(parts: &FrameParts<'_>) -> Result<CameraFrame, DecodeError> {
    let color: fg::RawImage = protobuf(TOPIC_COLOR, "foxglove.RawImage", parts.color)?;
    let depth: fg::RawImage = protobuf(TOPIC_DEPTH, "foxglove.RawImage", parts.depth)?;
    let calib: fg::CameraCalibration = protobuf(
        TOPIC_CALIBRATION,
        "foxglove.CameraCalibration",
        parts.calibration,
    )?;
    let header: Header = json(TOPIC_FRAME_HEADER, "sketchgrasp.Header", parts.header)?;
    let (w, h) = (header.frame.width, header.frame.height);
    if color.encoding != "rgb8" || color.step != w * 3 || color.data.len() != (w * h * 3) as usize {
        return Err(invalid(
            TOPIC_COLOR,
            format!(
                "expected a packed rgb8 image of {w}×{h} (the header's frame size, {} bytes), got encoding {:?}, {}×{}, step {}, {} bytes",
                w * h * 3,
                color.encoding,
                color.width,
                color.height,
                color.step,
                color.data.len()
            ),
        ));
    }
    if depth.encoding != "16UC1"
        || (depth.width, depth.height) != (w, h)
        || depth.step != w * 2
        || depth.data.len() != (w * h * 2) as usize
    {
        return Err(invalid(
            TOPIC_DEPTH,
            format!(
                "expected a packed 16UC1 image of {w}×{h} like the colour image, got encoding {:?}, {}×{}, step {}, {} bytes",
                depth.encoding,
                depth.width,
                depth.height,
                depth.step,
                depth.data.len()
            ),
        ));
    }
    if calib.k.len() != 9 {
        return Err(invalid(
            TOPIC_CALIBRATION,
            format!("K must have 9 entries, got {}", calib.k.len()),
        ));
    }
    let stamp = timestamp_ns(color.timestamp);
    if stamp != timestamp(header.capture_time_unix_ns).total_nanos() {
        return Err(invalid(
            TOPIC_FRAME_HEADER,
            format!(
                "frame {} header capture time {} ns does not match its image timestamp {} ns",
                header.seq, header.capture_time_unix_ns, stamp
            ),
        ));
    }
    Ok(CameraFrame {
        header,
        rgb: color.data.to_vec(),
        depth_mm: depth
            .data
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect(),
    })
}

pub fn decode_query(data: &[u8]) -> Result<SketchQuery, DecodeError> {
    json(TOPIC_SKETCH_QUERY, "sketchgrasp.SketchQuery", data)
}

pub fn decode_detections(data: &[u8]) -> Result<Detections, DecodeError> {
    json(TOPIC_DETECTIONS, "sketchgrasp.Detections", data)
}

pub fn decode_command(data: &[u8]) -> Result<GraspCommand, DecodeError> {
    json(TOPIC_COMMAND, "sketchgrasp.GraspCommand", data)
}

pub fn decode_outcome(data: &[u8]) -> Result<GraspOutcome, DecodeError> {
    json(TOPIC_OUTCOME, "sketchgrasp.GraspOutcome", data)
}

pub fn decode_annotations(data: &[u8]) -> Result<fg::ImageAnnotations, DecodeError> {
    protobuf(TOPIC_ANNOTATIONS, "foxglove.ImageAnnotations", data)
}

pub fn decode_log(data: &[u8]) -> Result<fg::Log, DecodeError> {
    protobuf(TOPIC_LOG, "foxglove.Log", data)
}

pub fn decode_tensor(topic: &str, data: &[u8]) -> Result<Tensor, DecodeError> {
    let t: TensorJson = json(topic, "sketchgrasp.Tensor", data)?;
    let bytes = base64::decode(&t.data)
        .ok_or_else(|| invalid(topic, "tensor data is not valid base64".to_string()))?;
    let elems: u64 = t.shape.iter().map(|&d| u64::from(d)).product();
    if elems * t.dtype.size() as u64 != bytes.len() as u64 {
        return Err(invalid(
            topic,
            format!(
                "tensor of shape {:?} {:?} needs {} bytes, data has {}",
                t.shape,
                t.dtype,
                elems * t.dtype.size() as u64,
                bytes.len()
            ),
        ));
    }
    if t.layout.chars().count() != t.shape.len() {
        return Err(invalid(
            topic,
            format!(
                "layout {:?} names {} axes but the shape has {}",
                t.layout,
                t.layout.chars().count(),
                t.shape.len()
            ),
        ));
    }
    Ok(Tensor {
        header: t.header,
        dtype: t.dtype,
        shape: t.shape,
        layout: t.layout,
        data: bytes,
    })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{FrameMeta, Grasp, StageStamp};

    fn header() -> Header {
        Header {
            seq: 7,
            query_id: 3,
            capture_time_unix_ns: 1_700_000_000_123_456_789,
            stamps: vec![StageStamp {
                stage: "camera".into(),
                received_ns: 10,
                computed_ns: 20,
                published_ns: 30,
            }],
            frame: FrameMeta {
                width: 5,
                height: 3,
                intrinsics: Intrinsics {
                    fx: 615.0,
                    fy: 615.5,
                    cx: 320.25,
                    cy: 240.0,
                },
                source: 1,
                has_depth: 1,
                scene_seed: 99,
                scene_width: 5,
                scene_height: 3,
            },
            tensor: Default::default(),
            category: "banana".into(),
        }
    }

    #[test]
    fn frame_round_trips_through_its_four_topics() {
        let (w, h) = (5u32, 3u32);
        let frame = CameraFrame {
            header: header(),
            rgb: (0..w * h * 3).map(|i| (i * 7) as u8).collect(),
            depth_mm: (0..w * h).map(|i| (i * 997) as u16).collect(),
        };
        let [c, d, k, hd] = encode_frame(&frame);
        assert_eq!(hd.part, "header");
        let back = decode_frame(&FrameParts {
            color: &c.data,
            depth: &d.data,
            calibration: &k.data,
            header: &hd.data,
        })
        .unwrap();
        assert_eq!(back, frame);
        // Depth mixed up with colour is caught, naming the topic.
        let err = decode_frame(&FrameParts {
            color: &d.data,
            depth: &d.data,
            calibration: &k.data,
            header: &hd.data,
        })
        .unwrap_err();
        assert!(err.to_string().contains(TOPIC_COLOR), "{err}");
    }

    #[test]
    fn annotations_are_stamped_like_their_image_and_exact_values_survive() {
        let det = Detections {
            header: header(),
            grasps: vec![
                Grasp {
                    x: 100.1,
                    y: 50.7,
                    w: 40.0,
                    h: 20.0,
                    theta_deg: 30.0,
                    score: 0.912_345_7,
                },
                Grasp {
                    x: 1.0e-7,
                    y: f32::MAX,
                    w: 0.1,
                    h: 3.0,
                    theta_deg: 179.9,
                    score: 0.1,
                },
            ],
        };
        let [ann, exact] = encode_detections(&det);
        let a = decode_annotations(&ann.data).unwrap();
        let image_ts = timestamp(det.header.capture_time_unix_ns);
        assert_eq!(a.timestamp, Some(image_ts));
        assert_eq!(a.points.len(), 2);
        assert_eq!(a.texts.len(), 2);
        for p in &a.points {
            assert_eq!(p.timestamp, Some(image_ts));
            assert_eq!(p.r#type, fg::points_annotation::Type::LineLoop as i32);
            assert_eq!(p.points.len(), 4);
        }
        assert!(a.texts[0].text.contains("0.91"), "{}", a.texts[0].text);
        let back = decode_detections(&exact.data).unwrap();
        for (g, b) in det.grasps.iter().zip(&back.grasps) {
            assert_eq!(g.score.to_bits(), b.score.to_bits());
            assert_eq!(g.y.to_bits(), b.y.to_bits());
            assert_eq!(g.x.to_bits(), b.x.to_bits());
        }
        assert_eq!(back, det);
    }

    #[test]
    fn tensor_round_trips_and_rejects_inconsistent_shape() {
        let data: Vec<u8> = (0..24)
            .flat_map(|i: u32| (i as f32).to_le_bytes())
            .collect();
        let t = Tensor {
            header: header(),
            dtype: DType::F32,
            shape: vec![1, 2, 3, 4],
            layout: "NHWC".into(),
            data,
        };
        let e = encode_tensor(TOPIC_IMAGE_FEATURES, SERVICE_IMAGE_FEATURES, &t);
        assert_eq!(decode_tensor(e.topic, &e.data).unwrap(), t);
        let mut bad = t.clone();
        bad.shape = vec![1, 2, 3, 5];
        let e = encode_tensor(TOPIC_IMAGE_FEATURES, SERVICE_IMAGE_FEATURES, &bad);
        let err = decode_tensor(e.topic, &e.data).unwrap_err();
        assert!(err.to_string().contains("needs 120 bytes"), "{err}");
    }

    #[test]
    fn schemas_are_the_foxglove_ones_and_ours_are_valid_json() {
        let raw = SchemaKind::RawImage.def();
        assert_eq!(raw.name, "foxglove.RawImage");
        assert_eq!(raw.encoding, "protobuf");
        assert!(!raw.data.is_empty());
        assert_eq!(
            SchemaKind::ImageAnnotations.def().name,
            "foxglove.ImageAnnotations"
        );
        assert_eq!(
            SchemaKind::CameraCalibration.def().name,
            "foxglove.CameraCalibration"
        );
        assert_eq!(SchemaKind::Log.def().name, "foxglove.Log");
        for k in [
            SchemaKind::Header,
            SchemaKind::SketchQuery,
            SchemaKind::Detections,
            SchemaKind::Tensor,
        ] {
            let d = k.def();
            assert_eq!(d.encoding, "jsonschema");
            let v: serde_json::Value = serde_json::from_slice(&d.data).unwrap();
            assert_eq!(v["type"], "object", "{}", d.name);
        }
    }

    #[test]
    fn bad_bytes_name_the_topic() {
        let err = decode_query(b"{\"strokes\": 3}").unwrap_err();
        assert!(err.to_string().contains(TOPIC_SKETCH_QUERY), "{err}");
        let err = decode_annotations(&[0xff, 0xff, 0xff]).unwrap_err();
        assert!(
            err.to_string().contains("foxglove.ImageAnnotations"),
            "{err}"
        );
    }
}
