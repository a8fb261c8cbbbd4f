//! The schema records: Foxglove's well-known protobuf schemas and our JSON Schemas.

use std::borrow::Cow;

use foxglove::messages as fg;
use foxglove::Encode;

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
                        "grasped_category": {"type": "string"},
                        "depth_source": {
                            "type": "integer",
                            "description": "Where the grasp depth came from: 0 the frame's depth image, 1 the table plane (no depth); absent in older recordings (0)"
                        }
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
