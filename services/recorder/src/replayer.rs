//! Replay: republishes a recording's camera frames and sketch queries into the same services the
//! camera and sketch source publish, with the recorded headers and bytes, so downstream processes
//! cannot tell replay from live.
//!
//! Pacing: by the recorded log times scaled by `rate`, or `max_speed`, which never drops a frame:
//! after each frame it waits for the pipeline's `grasp/detections` for that frame (backpressure
//! through the pipeline itself, instead of overwriting a frame the image encoder has not taken).
//! A frame recorded before the query it belongs to (a camera streaming before the sketch, or the
//! recorder taking a frame ahead of the query that came with it) cannot be detected until that
//! query is out, so its wait moves to just after the query ([`AckPlan`]).
//! SIGINT/SIGTERM stop it between messages.
//!
//! ```no_run
//! use sketchgrasp_recording::{reader::Recording, replay};
//! use sketchgrasp_recorder::replayer::{ReplayOptions, Replayer};
//! let rec = Recording::open("recordings/sample.mcap").unwrap();
//! let loaded = replay::load(&rec, &replay::Selection::default()).unwrap();
//! let replayer = Replayer::new("sg_demo_", &loaded.items, true).unwrap();
//! let stats = replayer.run(&loaded.items, &ReplayOptions { max_speed: true, ..Default::default() }).unwrap();
//! println!("{} frames, {} queries", stats.frames, stats.queries);
//! ```

use std::time::{Duration, Instant};

use anyhow::Context;
use sketchgrasp_ipc_types::{self as ipc, names};
use sketchgrasp_recording::convert;
use sketchgrasp_recording::replay::{Item, Timed};
use sketchgrasp_service_runtime::{Input, Output, Runtime};

#[derive(Clone, Debug)]
pub struct ReplayOptions {
    /// Speed factor on the recorded timing (2.0 = twice as fast).
    pub rate: f64,
    /// Start again from the beginning after the end (until SIGINT/SIGTERM).
    pub looped: bool,
    /// As fast as the pipeline takes frames, one frame in flight, never dropping.
    pub max_speed: bool,
    /// `max_speed`: how long to wait for a frame's detections before giving up.
    pub ack_timeout: Duration,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            rate: 1.0,
            looped: false,
            max_speed: false,
            ack_timeout: Duration::from_secs(60),
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReplayStats {
    pub frames: u64,
    pub queries: u64,
    pub passes: u64,
    /// True when SIGINT/SIGTERM ended the replay early.
    pub interrupted: bool,
}

/// Which frame's detections a max-speed replay waits for, and when. The grasp detector holds a
/// frame until the Fs of its query (or a newer one) has arrived, and a newer held frame replaces
/// an older one. So a frame whose query is not out yet is waited for right after that query,
/// and only the newest such frame: an older one is never answered.
#[derive(Debug, Default)]
pub struct AckPlan {
    last_query: Option<u64>,
    pending: Option<(u64, u64)>,
}

impl AckPlan {
    /// After publishing `item`: the frame `seq` whose detections to wait for now, if any.
    pub fn after(&mut self, item: &Item) -> Option<u64> {
        match item {
            Item::Frame(f) => {
                let (seq, query) = (f.header.seq, f.header.query_id);
                if self.last_query.is_some_and(|q| query <= q) {
                    // It also replaced any frame the detector was holding.
                    self.pending = None;
                    Some(seq)
                } else {
                    self.pending = Some((seq, query));
                    None
                }
            }
            Item::Query(q) => {
                let id = q.header.query_id;
                self.last_query = Some(self.last_query.map_or(id, |l| l.max(id)));
                match self.pending {
                    Some((seq, query)) if query <= id => {
                        self.pending = None;
                        Some(seq)
                    }
                    _ => None,
                }
            }
        }
    }
}

/// The publishing side of replay: the camera's and the sketch source's ports.
pub struct Replayer {
    rt: Runtime,
    frames: Output<[u8]>,
    queries: Output<ipc::SketchQuery>,
    acks: Option<Input<ipc::GraspDetections>>,
}

impl Replayer {
    /// Opens the ports on `prefix`. The frame service is sized for the largest recorded frame.
    /// `acks`: subscribe to `grasp/detections` (needed for `max_speed`); create it before the
    /// pipeline starts producing, so no detection is missed.
    pub fn new(prefix: &str, items: &[Timed], acks: bool) -> anyhow::Result<Self> {
        let max_len = items
            .iter()
            .filter_map(|t| match &t.item {
                Item::Frame(f) => Some(convert::frame_payload_len(f)),
                Item::Query(_) => None,
            })
            .max()
            .unwrap_or(ipc::frame_len(640, 480));
        let rt = Runtime::new(prefix, "replay")?;
        let frames = rt.slice_output::<u8>(names::CAMERA_FRAME, max_len)?;
        let queries = rt.output::<ipc::SketchQuery>(names::SKETCH_QUERY)?;
        let acks = if acks {
            Some(rt.input::<ipc::GraspDetections>(names::GRASP_DETECTIONS)?)
        } else {
            None
        };
        Ok(Self {
            rt,
            frames,
            queries,
            acks,
        })
    }

    fn publish(&self, item: &Item) -> anyhow::Result<()> {
        match item {
            Item::Frame(f) => {
                let len = convert::frame_payload_len(f);
                let mut sample = self
                    .frames
                    .publisher
                    .loan_slice_uninit(len)
                    .map_err(|e| anyhow::anyhow!("loaning a camera/frame sample: {e:?}"))?;
                let mut bytes = vec![0u8; len];
                *sample.user_header_mut() = convert::frame_to_ipc(f, &mut bytes)?;
                sample
                    .write_from_slice(&bytes)
                    .send()
                    .map_err(|e| anyhow::anyhow!("sending camera/frame: {e:?}"))?;
                self.frames.notify()?;
            }
            Item::Query(q) => {
                let (header, payload) = convert::query_to_ipc(q)?;
                let mut sample = self
                    .queries
                    .publisher
                    .loan_uninit()
                    .map_err(|e| anyhow::anyhow!("loaning a sketch/query sample: {e:?}"))?;
                *sample.user_header_mut() = header;
                sample
                    .write_payload(payload)
                    .send()
                    .map_err(|e| anyhow::anyhow!("sending sketch/query: {e:?}"))?;
                self.queries.notify()?;
            }
        }
        Ok(())
    }

    /// Sleeps until `deadline`, waking for SIGINT/SIGTERM; `false` when a signal arrived.
    fn sleep_until(&self, deadline: Instant) -> bool {
        loop {
            let now = Instant::now();
            if now >= deadline {
                return true;
            }
            if self.rt.node().wait(deadline - now).is_err() {
                return false;
            }
        }
    }

    /// Waits for the detections of frame `seq`; `Ok(false)` on SIGINT/SIGTERM.
    fn wait_for_detections(&self, seq: u64, timeout: Duration) -> anyhow::Result<bool> {
        let Some(acks) = &self.acks else {
            anyhow::bail!(
                "max-speed replay needs the grasp/detections subscriber (Replayer::new with acks)"
            );
        };
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(s) = acks
                .subscriber
                .receive()
                .map_err(|e| anyhow::anyhow!("receiving grasp/detections: {e:?}"))?
            {
                if s.user_header().seq == seq {
                    return Ok(true);
                }
            }
            let now = Instant::now();
            anyhow::ensure!(
                now < deadline,
                "no grasp/detections for frame {seq} within {timeout:?}: is the pipeline running on this prefix?"
            );
            // Event wake-up, bounded so a signal or the deadline is noticed.
            let step = (deadline - now).min(Duration::from_millis(200));
            acks.listener
                .timed_wait(|_| {}, step)
                .map_err(|e| anyhow::anyhow!("waiting on grasp/detections: {e:?}"))?;
            if self.rt.node().wait(Duration::ZERO).is_err() {
                return Ok(false);
            }
        }
    }

    /// Publishes `items` (from [`sketchgrasp_recording::replay::load`]) as the options say.
    pub fn run(&self, items: &[Timed], opts: &ReplayOptions) -> anyhow::Result<ReplayStats> {
        self.run_observed(items, opts, |_, _| {})
    }

    /// [`Replayer::run`], calling `published(item, now_ns)` after each message goes out: the
    /// items keep their recorded stamps, so a caller measuring this run's latency needs the
    /// replay's own publish times.
    pub fn run_observed(
        &self,
        items: &[Timed],
        opts: &ReplayOptions,
        mut published: impl FnMut(&Item, u64),
    ) -> anyhow::Result<ReplayStats> {
        anyhow::ensure!(
            opts.rate.is_finite() && opts.rate > 0.0,
            "--rate must be a positive number, got {}",
            opts.rate
        );
        let mut stats = ReplayStats::default();
        let Some(first) = items.first() else {
            return Ok(stats);
        };
        // Across passes: the pipeline keeps the last pass's query.
        let mut acks = AckPlan::default();
        loop {
            let t0 = Instant::now();
            for t in items {
                if !opts.max_speed {
                    let offset = t.log_time.saturating_sub(first.log_time) as f64 / opts.rate;
                    if !self.sleep_until(t0 + Duration::from_nanos(offset as u64)) {
                        stats.interrupted = true;
                        return Ok(stats);
                    }
                }
                self.publish(&t.item).with_context(|| {
                    format!("replaying the message recorded at {} ns", t.log_time)
                })?;
                published(&t.item, sketchgrasp_service_runtime::now_ns());
                match &t.item {
                    Item::Frame(_) => stats.frames += 1,
                    Item::Query(_) => stats.queries += 1,
                }
                if let Some(seq) = acks.after(&t.item).filter(|_| opts.max_speed) {
                    if !self.wait_for_detections(seq, opts.ack_timeout)? {
                        stats.interrupted = true;
                        return Ok(stats);
                    }
                }
            }
            stats.passes += 1;
            if !opts.looped || self.rt.node().wait(Duration::ZERO).is_err() {
                stats.interrupted = opts.looped;
                return Ok(stats);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_recording::model::{CameraFrame, Header, SketchQuery};

    fn frame(seq: u64, query_id: u64) -> Item {
        Item::Frame(CameraFrame {
            header: Header {
                seq,
                query_id,
                ..Default::default()
            },
            ..Default::default()
        })
    }

    fn query(query_id: u64) -> Item {
        Item::Query(SketchQuery {
            header: Header {
                query_id,
                ..Default::default()
            },
            ..Default::default()
        })
    }

    fn plan(items: &[Item]) -> Vec<Option<u64>> {
        let mut p = AckPlan::default();
        items.iter().map(|i| p.after(i)).collect()
    }

    #[test]
    fn frames_after_their_query_are_waited_for_at_once() {
        let items = [query(1), frame(0, 1), frame(1, 1)];
        assert_eq!(plan(&items), [None, Some(0), Some(1)]);
    }

    #[test]
    fn a_frame_recorded_before_its_query_is_waited_for_after_it() {
        let items = [frame(0, 1), query(1), frame(1, 1)];
        assert_eq!(plan(&items), [None, Some(0), Some(1)]);
        // Before any query only the newest frame is answered (it replaces the held one).
        let items = [frame(0, 0), frame(1, 0), query(1), frame(2, 1)];
        assert_eq!(plan(&items), [None, None, Some(1), Some(2)]);
    }

    #[test]
    fn a_switch_recorded_frame_first_waits_for_the_new_query() {
        let items = [query(1), frame(0, 1), frame(1, 2), query(2), frame(2, 2)];
        assert_eq!(plan(&items), [None, Some(0), None, Some(1), Some(2)]);
        // A frame of an older query is answered with the current one.
        let items = [query(2), frame(0, 1)];
        assert_eq!(plan(&items), [None, Some(0)]);
        // A held frame replaced by one that can be answered is not waited for later.
        let items = [query(1), frame(0, 2), frame(1, 1), query(2)];
        assert_eq!(plan(&items), [None, None, Some(1), None]);
    }
}
