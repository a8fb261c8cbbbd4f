//! The station's streams on the Foxglove WebSocket protocol (the `foxglove` crate's server), so
//! the Foxglove app shows them live at `ws://HOST:PORT`:
//!
//! | topic | schema |
//! |---|---|
//! | `/camera/image` | `foxglove.CompressedImage` (JPEG) |
//! | `/grasp/detections` | `foxglove.ImageAnnotations` (the grasps, stamped with their image's capture time) |
//! | `/sketch/query` | `sketchgrasp.SketchQuery` (JSON, as in recordings) |
//! | `/grasp/outcome` | `sketchgrasp.GraspOutcome` (JSON, as in recordings) |
//! | `/station/latency` | `sketchgrasp.Latency` (JSON: p50/p99 ms per stage over the last outcomes) |
//!
//! The annotations and JSON topics use the recorder's schemas and encoders, so a layout made for
//! a recording works live. Images are only encoded while a client subscribes to them. The
//! server advertises no client-publish capability: Foxglove clients can watch, not steer.

use std::sync::Arc;

use anyhow::Context as _;
use foxglove::messages::CompressedImage;
use foxglove::{Channel, ChannelBuilder, Context, RawChannel, Schema};
use sketchgrasp_ipc_types as ipc;
use sketchgrasp_recording::{convert, model, schemas};

use crate::state::View;

pub const TOPIC_IMAGE: &str = "/camera/image";
pub const TOPIC_LATENCY: &str = "/station/latency";

pub struct Fox {
    /// The server and the channels only hold it weakly: it must live as long as they do.
    _ctx: Arc<Context>,
    image: Channel<CompressedImage>,
    annotations: Arc<RawChannel>,
    query: Arc<RawChannel>,
    outcome: Arc<RawChannel>,
    latency: Arc<RawChannel>,
    handle: std::sync::Mutex<Option<foxglove::WebSocketServerHandle>>,
    pub port: u16,
}

fn raw(
    ctx: &Arc<Context>,
    topic: &str,
    kind: schemas::SchemaKind,
) -> anyhow::Result<Arc<RawChannel>> {
    let def = kind.def();
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding(def.message_encoding)
        .schema(Schema::new(def.name, def.encoding, def.data))
        .build_raw()
        .with_context(|| format!("creating the Foxglove channel {topic}"))
}

fn latency_schema() -> Schema {
    let stat = serde_json::json!({"type": "object", "properties": {
        "p50": {"type": "number"}, "p99": {"type": "number"}}});
    let schema = serde_json::json!({
        "type": "object",
        "description": "Per-stage latency over the station's last outcomes, milliseconds",
        "properties": {
            "outcomes": {"type": "integer"},
            "stages": {"type": "object", "additionalProperties": stat}
        }
    });
    Schema::new(
        "sketchgrasp.Latency",
        "jsonschema",
        schema.to_string().into_bytes(),
    )
}

impl Fox {
    /// Starts the server on `host:port` (inside a tokio runtime).
    pub async fn start(host: &str, port: u16) -> anyhow::Result<Fox> {
        let ctx = Context::new();
        let image = ChannelBuilder::new(TOPIC_IMAGE)
            .context(&ctx)
            .build::<CompressedImage>();
        let annotations = raw(
            &ctx,
            schemas::TOPIC_ANNOTATIONS,
            schemas::SchemaKind::ImageAnnotations,
        )?;
        let query = raw(
            &ctx,
            schemas::TOPIC_SKETCH_QUERY,
            schemas::SchemaKind::SketchQuery,
        )?;
        let outcome = raw(
            &ctx,
            schemas::TOPIC_OUTCOME,
            schemas::SchemaKind::GraspOutcome,
        )?;
        let latency = ChannelBuilder::new(TOPIC_LATENCY)
            .context(&ctx)
            .message_encoding("json")
            .schema(latency_schema())
            .build_raw()
            .context("creating the Foxglove channel /station/latency")?;
        let handle = foxglove::WebSocketServer::new()
            .name("sketchgrasp station")
            .context(&ctx)
            .bind(host, port)
            .start()
            .await
            .with_context(|| {
                format!(
                    "cannot serve Foxglove on {host}:{port} (pass another --foxglove-port, or 0 for none)"
                )
            })?;
        Ok(Fox {
            _ctx: ctx,
            port: handle.port(),
            image,
            annotations,
            query,
            outcome,
            latency,
            handle: std::sync::Mutex::new(Some(handle)),
        })
    }

    /// The view's image and grasps, only while someone subscribes to either.
    pub fn log_view(&self, view: &View) {
        let ts = view.frame.header.capture_time_unix_ns;
        let stamp = foxglove::messages::Timestamp::new(
            u32::try_from(ts / 1_000_000_000).unwrap_or(u32::MAX),
            (ts % 1_000_000_000) as u32,
        );
        if self.image.has_sinks() {
            self.image.log(&CompressedImage {
                timestamp: Some(stamp),
                frame_id: schemas::CAMERA_FRAME_ID.to_string(),
                data: foxglove::bytes::Bytes::from(view.jpeg().to_vec()),
                format: "jpeg".to_string(),
            });
        }
        if self.annotations.has_sinks() {
            let det = model::Detections {
                header: convert::header_from_ipc(&view.frame.header),
                grasps: view.grasps.iter().map(|&g| model::Grasp::from(g)).collect(),
            };
            let [annotations, _] = schemas::encode_detections(&det);
            self.annotations.log(&annotations.data);
        }
    }

    pub fn log_query(&self, h: &ipc::Header, q: &ipc::SketchQuery) {
        if let Ok(q) = convert::query_from_ipc(h, q) {
            self.query.log(&schemas::encode_query(&q).data);
        }
    }

    pub fn log_outcome(&self, h: &ipc::Header, o: &ipc::GraspOutcome) {
        self.outcome
            .log(&schemas::encode_outcome(&convert::outcome_from_ipc(h, o)).data);
    }

    pub fn log_latency(&self, outcomes: u64, stages: &[(String, f64, f64)]) {
        let stages: serde_json::Map<String, serde_json::Value> = stages
            .iter()
            .map(|(n, p50, p99)| (n.to_string(), serde_json::json!({"p50": p50, "p99": p99})))
            .collect();
        let doc = serde_json::json!({"outcomes": outcomes, "stages": stages});
        self.latency.log(doc.to_string().as_bytes());
    }

    /// Stops the server (inside the runtime it was started on).
    pub async fn stop(&self) {
        let handle = self.handle.lock().ok().and_then(|mut h| h.take());
        if let Some(h) = handle {
            h.stop().wait().await;
        }
    }
}
