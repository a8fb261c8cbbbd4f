//! Replay: republishes a recording's camera frames and sketch queries into the same services the
//! camera and sketch source publish, with the recorded headers and bytes, so downstream processes
//! cannot tell replay from live.
//!
//! Pacing: by the recorded log times scaled by `rate`, or `max_speed`, which never drops a frame:
//! after each frame it waits for the pipeline's `grasp/detections` for that frame (backpressure
//! through the pipeline itself, instead of overwriting a frame the image encoder has not taken).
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
                    Item::Frame(f) => {
                        stats.frames += 1;
                        if opts.max_speed
                            && !self.wait_for_detections(f.header.seq, opts.ack_timeout)?
                        {
                            stats.interrupted = true;
                            return Ok(stats);
                        }
                    }
                    Item::Query(_) => stats.queries += 1,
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
