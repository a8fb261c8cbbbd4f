//! What the station knows about the graph, updated by the service loop and read by the web side:
//! the current query, the newest view (a frame and the grasps detected on it), the last outcome
//! and the per-stage latency of the last [`LATENCY_WINDOW`] outcomes.
//!
//! A view pairs a frame with the detections computed from that very frame (matched by `seq`
//! from a short ring of recent frames), so the rectangles drawn over the image are the ones the
//! network found in it. While no detections come (no query yet), the newest frame is shown bare.

use std::collections::VecDeque;
use std::sync::{Arc, OnceLock};

use serde_json::{json, Value};
use sketchgrasp_ipc_types::{outcome_status, GraspRect, Header};

/// Outcomes the latency strip summarises.
pub const LATENCY_WINDOW: usize = 50;
/// Frames kept to pair detections with the frame they were computed on.
const FRAME_RING: usize = 8;
/// With no detections for this long, the newest frame is shown without grasps.
const STALE_DETECTIONS_NS: u64 = 1_000_000_000;

/// One camera frame, RGB8 copied out of shared memory.
#[derive(Debug)]
pub struct Frame {
    pub header: Header,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// A frame and the grasps detected on it; its JPEG forms are encoded once, on first request.
#[derive(Debug)]
pub struct View {
    pub frame: Arc<Frame>,
    pub grasps: Vec<GraspRect>,
    /// The query the grasps were computed for (0: no grasps).
    pub query_id: u64,
    jpeg: OnceLock<Arc<Vec<u8>>>,
    annotated: OnceLock<Arc<Vec<u8>>>,
}

impl View {
    pub fn new(frame: Arc<Frame>, grasps: Vec<GraspRect>, query_id: u64) -> Self {
        View {
            frame,
            grasps,
            query_id,
            jpeg: OnceLock::new(),
            annotated: OnceLock::new(),
        }
    }

    /// The frame as JPEG (the page and Foxglove draw the grasps themselves).
    pub fn jpeg(&self) -> Arc<Vec<u8>> {
        self.jpeg
            .get_or_init(|| {
                Arc::new(encode_jpeg(
                    &self.frame.rgb,
                    self.frame.width,
                    self.frame.height,
                ))
            })
            .clone()
    }

    /// The frame as JPEG with the grasp rectangles drawn in (`/api/frame.jpg`).
    pub fn annotated_jpeg(&self) -> Arc<Vec<u8>> {
        self.annotated
            .get_or_init(|| {
                let mut rgb = self.frame.rgb.clone();
                let (w, h) = (self.frame.width, self.frame.height);
                // Worst last, so the best grasp is drawn on top.
                for (rank, g) in self.grasps.iter().enumerate().rev() {
                    let color = if rank == 0 {
                        [30, 230, 50]
                    } else {
                        [255, 200, 25]
                    };
                    crate::draw::grasp(&mut rgb, w, h, g, color, if rank == 0 { 2 } else { 1 });
                }
                Arc::new(encode_jpeg(&rgb, w, h))
            })
            .clone()
    }
}

fn encode_jpeg(rgb: &[u8], width: u32, height: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity(rgb.len() / 8);
    let mut encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80);
    // The buffer always holds width × height RGB pixels (checked when the frame was copied), so
    // the encoder has nothing to refuse; an empty result would show as a broken image.
    let _ = encoder.encode(rgb, width, height, image::ExtendedColorType::Rgb8);
    out
}

/// The sketch the graph is answering.
#[derive(Clone, Debug, Default)]
pub struct Query {
    pub id: u64,
    pub category: String,
    pub strokes: Vec<Vec<[f32; 2]>>,
    /// When this station published it (CLOCK_MONOTONIC ns); 0 when another node did.
    pub sent_ns: u64,
    /// From publishing to the first detections computed with it, milliseconds.
    pub first_grasp_ms: Option<f64>,
}

/// The last grasp attempt.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub seq: u64,
    pub query_id: u64,
    pub status: u32,
    pub grasped_category: String,
}

/// Everything the page shows. `version` grows with every change the page should see.
#[derive(Debug, Default)]
pub struct State {
    pub version: u64,
    pub query: Option<Query>,
    pub view: Option<Arc<View>>,
    pub outcome: Option<Outcome>,
    frames: VecDeque<Arc<Frame>>,
    last_detections_ns: u64,
    latency: VecDeque<Header>,
    pub frames_seen: u64,
    pub outcomes_seen: u64,
}

impl State {
    /// A new camera frame; shown bare while no detections arrive.
    pub fn on_frame(&mut self, frame: Frame, now_ns: u64) {
        let frame = Arc::new(frame);
        self.frames_seen += 1;
        if self.frames.len() == FRAME_RING {
            self.frames.pop_front();
        }
        self.frames.push_back(frame.clone());
        let stale = now_ns.saturating_sub(self.last_detections_ns) > STALE_DETECTIONS_NS;
        if self.view.is_none() || stale {
            self.view = Some(Arc::new(View::new(frame, Vec::new(), 0)));
            self.version += 1;
        }
    }

    /// Detections for frame `h.seq`: paired with that frame when it is still in the ring.
    /// Returns the new view, if one was made.
    pub fn on_detections(
        &mut self,
        h: &Header,
        grasps: &[GraspRect],
        now_ns: u64,
    ) -> Option<Arc<View>> {
        self.last_detections_ns = now_ns;
        if let Some(q) = self.query.as_mut() {
            if q.id == h.query_id
                && q.sent_ns > 0
                && q.first_grasp_ms.is_none()
                && !grasps.is_empty()
            {
                q.first_grasp_ms = Some(now_ns.saturating_sub(q.sent_ns) as f64 / 1e6);
            }
        }
        let frame = self
            .frames
            .iter()
            .rev()
            .find(|f| f.header.seq == h.seq)?
            .clone();
        let view = Arc::new(View::new(frame, grasps.to_vec(), h.query_id));
        self.view = Some(view.clone());
        self.version += 1;
        Some(view)
    }

    /// A query seen on `sketch/query` (or just published by this station).
    pub fn on_query(&mut self, query: Query) {
        match self.query.as_mut() {
            // The same query twice: from the bus and from this station's publisher, in either
            // order; keep the publishing time.
            Some(q) if q.id == query.id => {
                if q.sent_ns == 0 {
                    q.sent_ns = query.sent_ns;
                }
            }
            _ => {
                self.query = Some(query);
                self.version += 1;
            }
        }
    }

    pub fn on_outcome(&mut self, h: &Header, outcome: Outcome) {
        self.outcomes_seen += 1;
        if self.latency.len() == LATENCY_WINDOW {
            self.latency.pop_front();
        }
        self.latency.push_back(*h);
        self.outcome = Some(outcome);
        self.version += 1;
    }

    /// Per stage (and end to end) p50 and p99 of the last outcomes, milliseconds: the demo's
    /// table (`sketchgrasp_profile::latency`) over the window.
    pub fn latency_ms(&self) -> Vec<(String, f64, f64)> {
        sketchgrasp_profile::latency::latency_table(self.latency.iter())
            .into_iter()
            .map(|(name, q)| (name, q[0], q[2]))
            .collect()
    }

    /// The `GET /api/state` document.
    pub fn to_json(&self) -> Value {
        let query = self.query.as_ref().map(|q| {
            json!({
                "id": q.id,
                "category": q.category,
                "strokes": q.strokes,
                "first_grasp_ms": q.first_grasp_ms,
            })
        });
        let (frame, grasps) = match &self.view {
            Some(v) => (
                json!({
                    "seq": v.frame.header.seq,
                    "width": v.frame.width,
                    "height": v.frame.height,
                    "query_id": v.query_id,
                }),
                v.grasps
                    .iter()
                    .map(|g| {
                        json!({"x": g.x, "y": g.y, "w": g.w, "h": g.h,
                               "theta_deg": g.theta_deg, "score": g.score})
                    })
                    .collect::<Vec<_>>(),
            ),
            None => (Value::Null, Vec::new()),
        };
        let outcome = self.outcome.as_ref().map(|o| {
            json!({
                "seq": o.seq,
                "query_id": o.query_id,
                "status": outcome_status::name(o.status),
                "grasped_category": o.grasped_category,
            })
        });
        let latency: serde_json::Map<String, Value> = self
            .latency_ms()
            .into_iter()
            .map(|(n, p50, p99)| (n.to_string(), json!({"p50": p50, "p99": p99})))
            .collect();
        json!({
            "query": query,
            "frame": frame,
            "grasps": grasps,
            "outcome": outcome,
            "latency_ms": latency,
            "frames_seen": self.frames_seen,
            "outcomes_seen": self.outcomes_seen,
        })
    }
}

/// A stage's received → published time, or end to end (camera published → executor published)
/// for `None`.
#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_ipc_types::Stage;

    fn frame(seq: u64) -> Frame {
        Frame {
            header: Header {
                seq,
                ..Header::default()
            },
            width: 4,
            height: 2,
            rgb: vec![seq as u8; 24],
        }
    }

    #[test]
    fn detections_pair_with_their_own_frame() {
        let mut s = State::default();
        s.on_frame(frame(0), 10);
        assert_eq!(s.view.as_ref().unwrap().frame.header.seq, 0);
        s.on_frame(frame(1), 20);
        s.on_frame(frame(2), 30);
        let g = GraspRect {
            score: 0.5,
            ..GraspRect::default()
        };
        let h = Header {
            seq: 1,
            query_id: 3,
            ..Header::default()
        };
        let v = s.on_detections(&h, &[g], 40).unwrap();
        assert_eq!((v.frame.header.seq, v.query_id, v.grasps.len()), (1, 3, 1));
        // A newer frame does not replace a fresh view with grasps...
        s.on_frame(frame(3), 50);
        assert_eq!(s.view.as_ref().unwrap().frame.header.seq, 1);
        // ...but does once detections stop coming.
        s.on_frame(frame(4), 40 + STALE_DETECTIONS_NS + 1);
        assert_eq!(s.view.as_ref().unwrap().frame.header.seq, 4);
        // Detections for a frame that left the ring make no view.
        let old = Header {
            seq: 0,
            ..Header::default()
        };
        for i in 5..20 {
            s.on_frame(frame(i), 0);
        }
        assert!(s.on_detections(&old, &[g], 0).is_none());
    }

    #[test]
    fn first_grasp_time_is_measured_once_per_query() {
        let mut s = State::default();
        s.on_frame(frame(0), 0);
        s.on_query(Query {
            id: 2,
            sent_ns: 1_000_000,
            ..Query::default()
        });
        let h = |q| Header {
            seq: 0,
            query_id: q,
            ..Header::default()
        };
        let g = [GraspRect::default()];
        s.on_detections(&h(1), &g, 2_000_000);
        assert_eq!(
            s.query.as_ref().unwrap().first_grasp_ms,
            None,
            "an older query's grasps"
        );
        s.on_detections(&h(2), &g, 5_000_000);
        s.on_detections(&h(2), &g, 9_000_000);
        assert_eq!(s.query.as_ref().unwrap().first_grasp_ms, Some(4.0));
    }

    #[test]
    fn latency_percentiles_over_the_window() {
        let mut s = State::default();
        for i in 1..=100u64 {
            let mut h = Header::default();
            h.stamp_mut(Stage::Camera).published_ns = 1_000;
            h.stamp_mut(Stage::GraspExecutor).received_ns = 1_000;
            h.stamp_mut(Stage::GraspExecutor).published_ns = 1_000 + i * 1_000_000;
            let o = Outcome {
                seq: i,
                query_id: 1,
                status: outcome_status::HIT,
                grasped_category: String::new(),
            };
            s.on_outcome(&h, o);
        }
        let l = s.latency_ms();
        let e2e = l.iter().find(|x| x.0 == "end_to_end").unwrap();
        // The window holds outcomes 51..=100 ms (HDR histogram: 3 significant digits).
        assert!(
            (e2e.1 - 75.0).abs() < 0.1 && (e2e.2 - 100.0).abs() < 0.1,
            "{e2e:?}"
        );
        assert!(
            l.iter().all(|x| x.0 != "camera"),
            "stages without stamps are left out"
        );
        let doc = s.to_json();
        assert_eq!(doc["outcome"]["status"], "hit");
        let p50 = doc["latency_ms"]["end_to_end"]["p50"].as_f64().unwrap();
        assert!((p50 - 75.0).abs() < 0.1, "{p50}");
    }
}
