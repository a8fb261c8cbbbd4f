//! The latency and process topics a recording carries beside the streams, plain JSON with JSON
//! Schemas so Foxglove plots them (`/sketchgrasp/latency.stages.image_encoder.duration_ms`,
//! `/sketchgrasp/processes.processes[:]{name=="camera"}.cpu_percent`). The recorder writes
//! one latency message per outcome it records (from the stamps the outcome's header carries)
//! and one processes message a second (from `/proc`). The schema is `sketchgrasp.FrameLatency`,
//! one frame's stamps, not the station's live `sketchgrasp.Latency` (p50/p99 over recent frames).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::schemas::{DecodeError, Encoded, SchemaKind};

pub const TOPIC_LATENCY: &str = "/sketchgrasp/latency";
pub const TOPIC_PROCESSES: &str = "/sketchgrasp/processes";
/// The `service` metadata of both: they are derived by the recorder, not a pipeline service.
pub const SERVICE_STATS: &str = "recorder/stats";

/// One stage of one frame: its CLOCK_MONOTONIC stamps and what they mean in milliseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageLatency {
    pub received_ns: u64,
    pub computed_ns: u64,
    pub published_ns: u64,
    /// received → published.
    pub duration_ms: f64,
    /// received → computed.
    pub compute_ms: f64,
}

/// One completed frame's latency.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Latency {
    pub seq: u64,
    pub query_id: u64,
    /// By stage name (`image_encoder`), for the stages the frame passed.
    pub stages: BTreeMap<String, StageLatency>,
    /// Transport gaps by service (`camera/frame`): the upstream publish → this stage's receive.
    pub hops_ms: BTreeMap<String, f64>,
    /// Camera published → executor published.
    pub end_to_end_ms: Option<f64>,
}

/// One process of the run at one moment.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ProcessStat {
    /// The iceoryx2 node name (the launch file's node name).
    pub name: String,
    pub pid: u32,
    /// CPU share since the previous reading; 100 = one core.
    pub cpu_percent: f64,
    pub rss_mib: f64,
}

/// Every process of the run at one reading.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Processes {
    /// CLOCK_MONOTONIC of the reading, on the stamps' clock.
    pub monotonic_ns: u64,
    pub processes: Vec<ProcessStat>,
}

pub(crate) fn latency_schema() -> serde_json::Value {
    let uint = serde_json::json!({"type": "integer", "minimum": 0});
    let ms = serde_json::json!({"type": "number"});
    serde_json::json!({
        "type": "object",
        "description": "One frame's per-stage latency from its header stamps (CLOCK_MONOTONIC ns; durations in ms)",
        "properties": {
            "seq": uint, "query_id": uint,
            "stages": {"type": "object", "additionalProperties": {
                "type": "object",
                "properties": {
                    "received_ns": uint, "computed_ns": uint, "published_ns": uint,
                    "duration_ms": ms, "compute_ms": ms
                },
                "required": ["received_ns", "computed_ns", "published_ns", "duration_ms", "compute_ms"]
            }},
            "hops_ms": {"type": "object", "additionalProperties": ms},
            "end_to_end_ms": {"type": ["number", "null"]}
        },
        "required": ["seq", "query_id", "stages", "hops_ms"]
    })
}

pub(crate) fn processes_schema() -> serde_json::Value {
    serde_json::json!({
        "type": "object",
        "description": "CPU share (100 = one core) and resident memory of every process of the run, from /proc",
        "properties": {
            "monotonic_ns": {"type": "integer", "minimum": 0},
            "processes": {"type": "array", "items": {
                "type": "object",
                "properties": {
                    "name": {"type": "string"}, "pid": {"type": "integer", "minimum": 0},
                    "cpu_percent": {"type": "number"}, "rss_mib": {"type": "number"}
                },
                "required": ["name", "pid", "cpu_percent", "rss_mib"]
            }}
        },
        "required": ["monotonic_ns", "processes"]
    })
}

pub fn encode_latency(l: &Latency) -> Encoded {
    Encoded {
        topic: TOPIC_LATENCY,
        service: SERVICE_STATS,
        part: "latency",
        schema: SchemaKind::Latency,
        data: serde_json::to_vec(l).unwrap_or_default(),
    }
}

pub fn encode_processes(p: &Processes) -> Encoded {
    Encoded {
        topic: TOPIC_PROCESSES,
        service: SERVICE_STATS,
        part: "processes",
        schema: SchemaKind::Processes,
        data: serde_json::to_vec(p).unwrap_or_default(),
    }
}

pub fn decode_latency(data: &[u8]) -> Result<Latency, DecodeError> {
    serde_json::from_slice(data).map_err(|source| DecodeError::Json {
        topic: TOPIC_LATENCY.into(),
        schema: "sketchgrasp.FrameLatency",
        source,
    })
}

pub fn decode_processes(data: &[u8]) -> Result<Processes, DecodeError> {
    serde_json::from_slice(data).map_err(|source| DecodeError::Json {
        topic: TOPIC_PROCESSES.into(),
        schema: "sketchgrasp.Processes",
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_round_trip_and_a_bad_message_is_named() {
        let mut l = Latency {
            seq: 3,
            end_to_end_ms: Some(12.5),
            ..Default::default()
        };
        l.stages.insert(
            "camera".into(),
            StageLatency {
                duration_ms: 1.0,
                ..Default::default()
            },
        );
        l.hops_ms.insert("camera/frame".into(), 0.2);
        assert_eq!(decode_latency(&encode_latency(&l).data).unwrap(), l);
        let p = Processes {
            monotonic_ns: 9,
            processes: vec![ProcessStat {
                name: "camera".into(),
                pid: 4,
                cpu_percent: 50.0,
                rss_mib: 12.0,
            }],
        };
        assert_eq!(decode_processes(&encode_processes(&p).data).unwrap(), p);
        let err = decode_processes(b"{").unwrap_err().to_string();
        assert!(err.contains(TOPIC_PROCESSES), "{err}");
    }
}
