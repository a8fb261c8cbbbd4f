//! One timeline of a run across its processes, built from the stamps the outcome headers carry
//! and the `/proc` readings: a track per process, a slice per stage per frame, a slice per
//! transport hop, flows that follow each frame (and each sketch query) through the processes,
//! and counters. [`crate::chrome`] writes it as Chrome trace-event JSON, [`crate::png`] draws it.

use std::collections::{BTreeMap, BTreeSet};

use sketchgrasp_ipc_types::{Header, Stage};

use crate::latency::{end_to_end_ns, HOPS};
use crate::procs::{GraphProcess, ProcSample};

/// The node names a stage's process may have: the launch files' names (the station publishes
/// the sketch queries in its graph).
pub fn stage_nodes(stage: Stage) -> &'static [&'static str] {
    match stage {
        Stage::Camera => &["camera"],
        Stage::SketchSource => &["sketch-source", "station"],
        Stage::SketchEncoder => &["sketch-encoder"],
        Stage::ImageEncoder => &["image-encoder"],
        Stage::GraspDetector => &["grasp-detector"],
        Stage::GraspExecutor => &["grasp-executor"],
    }
}

/// A process track.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub name: String,
    pub pid: u32,
    /// Stage order, for sorting (processes that are no stage come last).
    pub order: usize,
    /// When the process was first and last seen alive (0, 0: never sampled).
    pub seen_ns: (u64, u64),
}

/// The row of a track a slice sits on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Lane {
    /// The stage's own work: received → published.
    Stage,
    /// Waiting for the input: the upstream publish → this stage's receive.
    Transport,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Slice {
    pub track: usize,
    pub lane: Lane,
    /// Stage name (`image_encoder`) or the service of a hop (`camera/frame`).
    pub name: &'static str,
    pub start_ns: u64,
    pub end_ns: u64,
    /// received → computed, for stage slices.
    pub compute_ns: Option<u64>,
    /// The frame it belongs to; `None` for the sketch stages, which run once per query.
    pub frame: Option<u64>,
    pub query: u64,
}

/// One frame's (or query's) path: the slices it passed, in order, by index into `slices`.
#[derive(Clone, Debug, PartialEq)]
pub struct Flow {
    pub id: u64,
    pub name: &'static str,
    pub slices: Vec<usize>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Counter {
    pub track: usize,
    pub name: &'static str,
    pub t_ns: u64,
    pub value: f64,
}

/// A frame from the camera's receive (its trigger) to the executor's publish.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameSpan {
    pub seq: u64,
    pub start_ns: u64,
    pub end_ns: u64,
    pub end_to_end_ns: u64,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Timeline {
    pub tracks: Vec<Track>,
    pub slices: Vec<Slice>,
    pub flows: Vec<Flow>,
    pub counters: Vec<Counter>,
    pub frames: Vec<FrameSpan>,
}

/// Flow ids of queries live above the frame ids.
const QUERY_FLOW_BASE: u64 = 1 << 40;

impl Timeline {
    /// Builds the timeline of `headers` (one per completed frame: the executor's outcome header,
    /// which carries every stage's stamps) on the processes seen in `samples` and `processes`.
    pub fn build(headers: &[Header], processes: &[GraphProcess], samples: &[ProcSample]) -> Self {
        let mut t = Timeline::default();
        let mut seen: BTreeMap<(String, u32), (u64, u64)> = BTreeMap::new();
        for p in processes {
            seen.entry((p.name.clone(), p.pid)).or_insert((0, 0));
        }
        for s in samples {
            let e = seen.entry((s.name.clone(), s.pid)).or_insert((0, 0));
            *e = if e.0 == 0 {
                (s.t_ns, s.t_ns)
            } else {
                (e.0.min(s.t_ns), e.1.max(s.t_ns))
            };
        }
        for ((name, pid), seen_ns) in seen {
            let order = Stage::ALL
                .iter()
                .position(|&st| stage_nodes(st).contains(&name.as_str()))
                .unwrap_or(Stage::ALL.len());
            t.tracks.push(Track {
                name,
                pid,
                order,
                seen_ns,
            });
        }
        t.tracks.sort_by_key(|k| (k.order, k.seen_ns.0, k.pid));

        // A replayed frame has only the replay's publish stamp: it starts there.
        let headers: Vec<Header> = headers
            .iter()
            .map(|h| {
                let mut h = *h;
                let cam = h.stamp_mut(Stage::Camera);
                if cam.received_ns == 0 {
                    cam.received_ns = cam.published_ns;
                    cam.computed_ns = cam.published_ns;
                }
                h
            })
            .collect();
        // One frame once: a restarted camera may repeat a seq, its frames are told apart by time.
        let mut frames: Vec<&Header> = headers
            .iter()
            .filter(|h| end_to_end_ns(h).is_some() && h.stamp(Stage::Camera).received_ns > 0)
            .collect();
        frames.sort_by_key(|h| h.stamp(Stage::Camera).received_ns);
        frames.dedup_by_key(|h| (h.seq, h.stamp(Stage::Camera).published_ns));
        let mut queries_done = BTreeSet::new();
        for (i, h) in frames.iter().enumerate() {
            let mut path = Vec::new();
            // The sketch stages run once per query: drawn once, flowing into this frame's detector.
            let query_path =
                if queries_done.insert((h.query_id, h.stamp(Stage::SketchEncoder).published_ns)) {
                    let mut qp = Vec::new();
                    for stage in [Stage::SketchSource, Stage::SketchEncoder] {
                        if let Some(s) = t.stage_slice(h, stage, None) {
                            qp.push(s);
                        }
                    }
                    if let Some(s) = t.hop_slice(h, 0, None) {
                        qp.insert(1.min(qp.len()), s);
                    }
                    qp
                } else {
                    Vec::new()
                };
            let seq = Some(h.seq);
            for (k, stage) in [
                Stage::Camera,
                Stage::ImageEncoder,
                Stage::GraspDetector,
                Stage::GraspExecutor,
            ]
            .into_iter()
            .enumerate()
            {
                if k > 0 {
                    if let Some(s) = t.hop_slice(h, k, seq) {
                        path.push(s);
                    }
                }
                if let Some(s) = t.stage_slice(h, stage, seq) {
                    path.push(s);
                }
            }
            let detector = path
                .iter()
                .copied()
                .find(|&s| t.slices[s].name == Stage::GraspDetector.name());
            if let (false, Some(d)) = (query_path.is_empty(), detector) {
                let mut qp = query_path;
                qp.push(d);
                t.flows.push(Flow {
                    id: QUERY_FLOW_BASE + i as u64,
                    name: "query",
                    slices: qp,
                });
            }
            if path.len() >= 2 {
                t.flows.push(Flow {
                    id: i as u64 + 1,
                    name: "frame",
                    slices: path,
                });
            }
            let cam = h.stamp(Stage::Camera);
            t.frames.push(FrameSpan {
                seq: h.seq,
                start_ns: cam.received_ns,
                end_ns: h.stamp(Stage::GraspExecutor).published_ns,
                end_to_end_ns: end_to_end_ns(h).unwrap_or(0),
            });
        }
        t.add_counters(&frames, samples);
        t
    }

    /// The track of `stage`'s process at time `t_ns`: of the processes with one of its names, the
    /// one alive then (a restarted stage has a new pid), else the first.
    fn track_of(&self, stage: Stage, t_ns: u64) -> Option<usize> {
        let names = stage_nodes(stage);
        let mut best = None;
        for (i, tr) in self.tracks.iter().enumerate() {
            if !names.contains(&tr.name.as_str()) {
                continue;
            }
            let (a, b) = tr.seen_ns;
            // Sampled every fraction of a second: alive a little before the first reading.
            let alive = a == 0 || (t_ns + 1_000_000_000 >= a && t_ns <= b + 1_000_000_000);
            if alive || best.is_none() {
                best = Some(i);
                if alive {
                    break;
                }
            }
        }
        best
    }

    fn stage_slice(&mut self, h: &Header, stage: Stage, frame: Option<u64>) -> Option<usize> {
        let s = h.stamp(stage);
        if s.received_ns == 0 || s.published_ns < s.received_ns {
            return None;
        }
        let track = self.track_of(stage, s.received_ns)?;
        self.slices.push(Slice {
            track,
            lane: Lane::Stage,
            name: stage.name(),
            start_ns: s.received_ns,
            end_ns: s.published_ns,
            compute_ns: (s.computed_ns >= s.received_ns).then(|| s.computed_ns - s.received_ns),
            frame,
            query: h.query_id,
        });
        Some(self.slices.len() - 1)
    }

    fn hop_slice(&mut self, h: &Header, hop: usize, frame: Option<u64>) -> Option<usize> {
        let (name, from, to) = HOPS[hop];
        let (p, r) = (h.stamp(from).published_ns, h.stamp(to).received_ns);
        if p == 0 || r < p {
            return None;
        }
        let track = self.track_of(to, r)?;
        self.slices.push(Slice {
            track,
            lane: Lane::Transport,
            name,
            start_ns: p,
            end_ns: r,
            compute_ns: None,
            frame,
            query: h.query_id,
        });
        Some(self.slices.len() - 1)
    }

    /// CPU% and RSS per process; frames dropped (numbered by the camera, never completed) on
    /// the camera's track; the frames waiting in each stage's input (published upstream, not yet
    /// received) on the receiving stage's track, counted over the completed frames.
    fn add_counters(&mut self, frames: &[&Header], samples: &[ProcSample]) {
        for s in samples {
            if let Some(track) = self
                .tracks
                .iter()
                .position(|t| t.pid == s.pid && t.name == s.name)
            {
                self.counters.push(Counter {
                    track,
                    name: "cpu %",
                    t_ns: s.t_ns,
                    value: s.cpu_percent,
                });
                self.counters.push(Counter {
                    track,
                    name: "rss MiB",
                    t_ns: s.t_ns,
                    value: s.rss_bytes as f64 / (1 << 20) as f64,
                });
            }
        }
        let mut dropped = 0u64;
        let mut last_seq: Option<u64> = None;
        for h in frames {
            let t_ns = h.stamp(Stage::GraspExecutor).published_ns;
            if let Some(prev) = last_seq {
                dropped += h.seq.saturating_sub(prev + 1);
            }
            last_seq = Some(last_seq.map_or(h.seq, |p| p.max(h.seq)));
            if let Some(track) = self.track_of(Stage::Camera, t_ns) {
                self.counters.push(Counter {
                    track,
                    name: "frames dropped",
                    t_ns,
                    value: dropped as f64,
                });
            }
        }
        for &(_, from, to) in &HOPS[1..] {
            // +1 at each publish, -1 at each receive, in time order.
            let mut edges: Vec<(u64, i64)> = Vec::new();
            for h in frames {
                let (p, r) = (h.stamp(from).published_ns, h.stamp(to).received_ns);
                if p > 0 && r >= p {
                    edges.push((p, 1));
                    edges.push((r, -1));
                }
            }
            edges.sort();
            let mut depth = 0i64;
            for (t_ns, d) in edges {
                depth += d;
                if let Some(track) = self.track_of(to, t_ns) {
                    self.counters.push(Counter {
                        track,
                        name: "input queue",
                        t_ns,
                        value: depth.max(0) as f64,
                    });
                }
            }
        }
        self.counters.sort_by_key(|c| (c.track, c.t_ns));
    }

    /// The frame with the longest end to end, and that length.
    pub fn worst_frame(&self) -> Option<FrameSpan> {
        self.frames.iter().copied().max_by_key(|f| f.end_to_end_ns)
    }

    /// The frame at the `q` quantile of end to end (0.99: the p99 frame).
    pub fn frame_at_quantile(&self, q: f64) -> Option<FrameSpan> {
        let mut f = self.frames.clone();
        f.sort_by_key(|f| f.end_to_end_ns);
        let i = ((f.len() as f64 * q).ceil() as usize).clamp(1, f.len().max(1)) - 1;
        f.get(i).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_ipc_types::StageStamp;

    /// A frame whose stages each take 10 ns after a 1 ns hop, from `t0`.
    fn frame(seq: u64, t0: u64) -> Header {
        let mut h = Header {
            seq,
            query_id: 1,
            ..Header::default()
        };
        let mut t = t0;
        for stage in [
            Stage::Camera,
            Stage::ImageEncoder,
            Stage::GraspDetector,
            Stage::GraspExecutor,
        ] {
            *h.stamp_mut(stage) = StageStamp {
                received_ns: t,
                computed_ns: t + 9,
                published_ns: t + 10,
            };
            t += 11;
        }
        h
    }

    #[test]
    fn frames_become_slices_flows_and_counters_on_their_processes() {
        let procs: Vec<GraphProcess> = [
            "camera",
            "image-encoder",
            "grasp-detector",
            "grasp-executor",
        ]
        .iter()
        .zip(1..)
        .map(|(n, pid)| GraphProcess {
            name: n.to_string(),
            pid,
        })
        .collect();
        // Frame 1 never completed: one dropped. Frame 0 arrives twice (a repeated outcome).
        let headers = [frame(0, 100), frame(0, 100), frame(2, 1_000)];
        let t = Timeline::build(&headers, &procs, &[]);
        assert_eq!(t.frames.len(), 2);
        assert_eq!((t.frames[0].start_ns, t.frames[0].end_ns), (100, 143));
        // Four stages and three hops per frame, each inside its frame's span.
        assert_eq!(t.slices.len(), 14);
        for s in &t.slices {
            let f = t.frames.iter().find(|f| Some(f.seq) == s.frame).unwrap();
            assert!(s.start_ns >= f.start_ns && s.end_ns <= f.end_ns, "{s:?}");
        }
        let executor = t
            .tracks
            .iter()
            .position(|k| k.name == "grasp-executor")
            .unwrap();
        assert!(t
            .slices
            .iter()
            .any(|s| s.name == "grasp_executor" && s.track == executor));
        // One flow per frame, camera to executor through every hop.
        assert_eq!(t.flows.len(), 2);
        assert_eq!(t.flows[0].slices.len(), 7);
        let last = t
            .counters
            .iter()
            .rfind(|c| c.name == "frames dropped")
            .unwrap();
        assert_eq!(last.value, 1.0);
        assert_eq!(t.worst_frame().unwrap().end_to_end_ns, 33);
    }

    #[test]
    fn chrome_events_name_every_process_and_bind_each_flow() {
        let procs = vec![
            GraphProcess {
                name: "camera".into(),
                pid: 7,
            },
            GraphProcess {
                name: "grasp-executor".into(),
                pid: 8,
            },
        ];
        let t = Timeline::build(&[frame(0, 100)], &procs, &[]);
        let doc = crate::chrome::trace_json(&t, "test");
        assert_eq!(doc["otherData"]["clock"], "CLOCK_MONOTONIC");
        let ev = doc["traceEvents"].as_array().unwrap();
        let named = |pid: u64| {
            ev.iter()
                .any(|e| e["ph"] == "M" && e["name"] == "process_name" && e["pid"] == pid)
        };
        assert!(named(7) && named(8));
        let phases: Vec<&str> = ev
            .iter()
            .filter_map(|e| e["ph"].as_str())
            .filter(|p| ["s", "t", "f"].contains(p))
            .collect();
        // The camera, the grasp/detections hop into the executor, the executor: the stages between
        // have no process in this list, so they are left out.
        assert_eq!(phases, ["s", "t", "f"]);
    }
}
