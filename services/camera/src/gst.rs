//! The GStreamer frame source (`--source gst --pipeline '...'`): webcams (`v4l2src`), IP cameras
//! (`rtspsrc ! decodebin`), video files (`filesrc location=F ! decodebin`), vendor plugins.
//!
//! The user's pipeline is followed by `videorate ! videoconvert ! videoscale ! capsfilter` to RGB
//! at the camera's size (or to 16-bit depth in millimetres, for `--depth-pipeline`), then an appsink that keeps only the newest frame (a robot wants the
//! current view, not a queue of old ones). Frames are copied out of GStreamer's buffer (its rows
//! may be padded) when they arrive, stamped with the arrival time, and published by the camera's
//! loop.
//!
//! A pipeline that does not parse, an unknown element, caps that cannot be negotiated, a missing
//! or busy device: [`GstSource::start`] fails with GStreamer's message and the element that gave
//! it. Once running, end of stream or an error (a device unplugged, a stream gone) is logged and
//! the pipeline restarted with backoff (0.5 s doubling to 8 s), so the graph keeps running.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use gstreamer as gst;
use gstreamer::prelude::*;
use gstreamer_app as gst_app;
use gstreamer_video as gst_video;
use sketchgrasp_service_runtime::{log, now_ns, unix_now_ns};

const NAME: &str = "camera";
const SINK: &str = "sketchgrasp_sink";
const FIRST_BACKOFF: Duration = Duration::from_millis(500);
const MAX_BACKOFF: Duration = Duration::from_secs(8);

/// What a pipeline delivers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pixels {
    /// Colour: RGB8.
    Rgb,
    /// Depth in millimetres: GRAY16_LE, scaled with nearest neighbours (no invented depths at
    /// object edges).
    DepthMm,
}

impl Pixels {
    fn caps_format(self) -> &'static str {
        match self {
            Pixels::Rgb => "RGB",
            Pixels::DepthMm => "GRAY16_LE",
        }
    }
    fn bytes(self) -> usize {
        match self {
            Pixels::Rgb => 3,
            Pixels::DepthMm => 2,
        }
    }
}

/// One frame as it left the appsink: tightly packed rows (RGB8, or little-endian u16 depth).
#[derive(Clone)]
pub struct GstFrame {
    /// Shared, so that the camera hands the newest frame on without copying it.
    pub data: std::sync::Arc<Vec<u8>>,
    /// CLOCK_MONOTONIC and wall-clock time of its arrival at the appsink.
    pub arrived_ns: u64,
    pub arrived_unix_ns: u64,
}

pub struct GstSource {
    /// The full description; a restart builds the pipeline anew from it (`decodebin`'s pads,
    /// a device's handle: nothing of the old one is reused).
    description: String,
    width: u32,
    height: u32,
    pixels: Pixels,
    pipeline: gst::Element,
    latest: Arc<Mutex<Option<GstFrame>>>,
    /// Frames the appsink delivered since the pipeline (re)started.
    delivered: Arc<AtomicU64>,
    restart_at: Option<Instant>,
    backoff: Duration,
}

/// The full pipeline description for the user's part.
pub fn description(user: &str, pixels: Pixels, width: u32, height: u32, max_fps: f64) -> String {
    // `videorate` drops frames above the camera's rate; it never duplicates them.
    let rate = if max_fps > 0.0 {
        format!(
            "videorate drop-only=true max-rate={} ! ",
            max_fps.ceil() as u32
        )
    } else {
        String::new()
    };
    let (format, scale) = match pixels {
        Pixels::Rgb => (pixels.caps_format(), "videoscale"),
        Pixels::DepthMm => (pixels.caps_format(), "videoscale method=nearest-neighbour"),
    };
    format!(
        "{user} ! {rate}videoconvert ! {scale} ! video/x-raw,format={format},width={width},height={height} \
         ! appsink name={SINK} max-buffers=1 drop=true sync=true"
    )
}

/// Copies a sample's rows (GStreamer pads each to its stride) into a packed buffer.
fn packed(
    sample: &gst::Sample,
    pixels: Pixels,
    width: u32,
    height: u32,
) -> Result<Vec<u8>, String> {
    let caps = sample.caps().ok_or("a sample without caps")?;
    let info = gst_video::VideoInfo::from_caps(caps).map_err(|e| e.to_string())?;
    if info.width() != width || info.height() != height {
        return Err(format!(
            "a {}x{} frame, {width}x{height} negotiated",
            info.width(),
            info.height()
        ));
    }
    let buffer = sample.buffer().ok_or("a sample without a buffer")?;
    let map = buffer.map_readable().map_err(|e| e.to_string())?;
    let stride = info.stride()[0] as usize;
    pack_rows(
        map.as_slice(),
        stride,
        width as usize * pixels.bytes(),
        height as usize,
    )
}

/// `rows` rows of `row` bytes each, every `stride` bytes in `data`, packed.
fn pack_rows(data: &[u8], stride: usize, row: usize, rows: usize) -> Result<Vec<u8>, String> {
    if stride < row || data.len() < stride * (rows.max(1) - 1) + row {
        return Err(format!(
            "a buffer of {} bytes for {rows} rows of {row} (stride {stride})",
            data.len()
        ));
    }
    let mut out = Vec::with_capacity(row * rows);
    for r in 0..rows {
        out.extend_from_slice(&data[r * stride..r * stride + row]);
    }
    Ok(out)
}

/// A bus error as one line: the element, GStreamer's message and its debug detail, with the
/// cause named when it is a caps negotiation.
fn describe(msg: &gst::Message, pixels: Pixels, width: u32, height: u32) -> String {
    let gst::MessageView::Error(err) = msg.view() else {
        return format!("{msg:?}");
    };
    let element = msg
        .src()
        .map(|s| s.path_string().to_string())
        .unwrap_or_else(|| "the pipeline".into());
    // Debug details span lines; a log line does not.
    let debug = err
        .debug()
        .map(|d| d.split_whitespace().collect::<Vec<_>>().join(" "))
        .unwrap_or_default();
    let cause = if debug.contains("not-negotiated") {
        format!(
            "caps cannot be negotiated to {} {width}x{height}: ",
            pixels.caps_format()
        )
    } else {
        String::new()
    };
    format!("{cause}{element}: {} ({debug})", err.error())
}

impl GstSource {
    /// Parses and starts the pipeline and waits for its first frame (up to `first_frame`).
    pub fn start(
        user: &str,
        pixels: Pixels,
        width: u32,
        height: u32,
        max_fps: f64,
        first_frame: Duration,
    ) -> anyhow::Result<Self> {
        gst::init().context("GStreamer does not initialise")?;
        let description = description(user, pixels, width, height, max_fps);
        let latest: Arc<Mutex<Option<GstFrame>>> = Arc::default();
        let delivered: Arc<AtomicU64> = Arc::default();
        let pipeline = build(&description, pixels, (width, height), &latest, &delivered).map_err(|e| {
            // An encoded stream cannot be linked to the conversion to RGB.
            let hint = if e.to_string().contains("could not link") {
                " (the pipeline must end in raw video: add `! decodebin` after an encoded source)"
            } else {
                ""
            };
            anyhow::anyhow!("the GStreamer pipeline {user:?} does not parse: {e}{hint}")
        })?;
        let mut source = Self {
            description,
            width,
            height,
            pixels,
            pipeline,
            latest,
            delivered,
            restart_at: None,
            backoff: FIRST_BACKOFF,
        };
        source.wait_first_frame(user, first_frame)?;
        Ok(source)
    }

    fn wait_first_frame(&mut self, user: &str, timeout: Duration) -> anyhow::Result<()> {
        let (pixels, width, height) = (self.pixels, self.width, self.height);
        let bus = self.pipeline.bus().context("the pipeline has no bus")?;
        if self.pipeline.set_state(gst::State::Playing).is_err() {
            // The reason is on the bus.
            if let Some(msg) = bus.timed_pop_filtered(
                gst::ClockTime::from_mseconds(500),
                &[gst::MessageType::Error],
            ) {
                bail!(
                    "the GStreamer pipeline {user:?} does not start: {}",
                    describe(&msg, pixels, width, height)
                );
            }
            bail!("the GStreamer pipeline {user:?} does not start");
        }
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.latest.lock().is_ok_and(|s| s.is_some()) {
                return Ok(());
            }
            let Some(msg) = bus.timed_pop_filtered(
                gst::ClockTime::from_mseconds(20),
                &[gst::MessageType::Error, gst::MessageType::Eos],
            ) else {
                continue;
            };
            let _ = self.pipeline.set_state(gst::State::Null);
            match msg.view() {
                gst::MessageView::Eos(_) => {
                    bail!("the GStreamer pipeline {user:?} ended before its first frame")
                }
                _ => bail!(
                    "the GStreamer pipeline {user:?} failed: {}",
                    describe(&msg, pixels, width, height)
                ),
            }
        }
        let _ = self.pipeline.set_state(gst::State::Null);
        bail!(
            "the GStreamer pipeline {user:?} gave no frame in {:.1} s",
            timeout.as_secs_f64()
        )
    }

    /// The newest frame since the last call, if any. Handles the bus first: end of stream or an
    /// error stops the pipeline and schedules a restart, which a later call carries out.
    pub fn poll(&mut self) -> Option<GstFrame> {
        if let Some(bus) = self.pipeline.bus() {
            if let Some(msg) = bus.pop_filtered(&[gst::MessageType::Error, gst::MessageType::Eos]) {
                let what = match msg.view() {
                    gst::MessageView::Eos(_) => "end of stream".to_string(),
                    _ => describe(&msg, self.pixels, self.width, self.height),
                };
                log!(
                    NAME,
                    "GStreamer: {what} after {} frames; restarting in {:.1} s",
                    self.delivered.swap(0, Ordering::Relaxed),
                    self.backoff.as_secs_f64()
                );
                let _ = self.pipeline.set_state(gst::State::Null);
                self.restart_at = Some(Instant::now() + self.backoff);
                self.backoff = (self.backoff * 2).min(MAX_BACKOFF);
            }
        }
        if self.restart_at.is_some_and(|t| Instant::now() >= t) {
            self.restart_at = None;
            match self.restart() {
                Ok(()) => log!(NAME, "GStreamer: pipeline restarted"),
                Err(e) => {
                    log!(
                        NAME,
                        "GStreamer: the pipeline does not restart ({e:#}); trying again in {:.1} s",
                        self.backoff.as_secs_f64()
                    );
                    self.restart_at = Some(Instant::now() + self.backoff);
                    self.backoff = (self.backoff * 2).min(MAX_BACKOFF);
                }
            }
        }
        let frame = self.latest.lock().ok()?.take()?;
        // Running again: the next failure waits the shortest time.
        if self.delivered.load(Ordering::Relaxed) >= 2 {
            self.backoff = FIRST_BACKOFF;
        }
        Some(frame)
    }

    fn restart(&mut self) -> anyhow::Result<()> {
        let size = (self.width, self.height);
        self.pipeline = build(
            &self.description,
            self.pixels,
            size,
            &self.latest,
            &self.delivered,
        )?;
        self.pipeline
            .set_state(gst::State::Playing)
            .map(|_| ())
            .map_err(|e| anyhow::anyhow!("{e}"))
    }
}

/// The pipeline of `description`, its appsink delivering into `latest`.
fn build(
    description: &str,
    pixels: Pixels,
    (width, height): (u32, u32),
    latest: &Arc<Mutex<Option<GstFrame>>>,
    delivered: &Arc<AtomicU64>,
) -> anyhow::Result<gst::Element> {
    let pipeline = gst::parse::launch(description)?;
    let sink = pipeline
        .downcast_ref::<gst::Bin>()
        .and_then(|bin| bin.by_name(SINK))
        .and_then(|e| e.downcast::<gst_app::AppSink>().ok())
        .context("the pipeline has no appsink")?;
    let (slot, count) = (latest.clone(), delivered.clone());
    sink.set_callbacks(
        gst_app::AppSinkCallbacks::builder()
            .new_sample(move |sink| {
                let (arrived_ns, arrived_unix_ns) = (now_ns(), unix_now_ns());
                let sample = sink.pull_sample().map_err(|_| gst::FlowError::Eos)?;
                match packed(&sample, pixels, width, height) {
                    Ok(data) => {
                        count.fetch_add(1, Ordering::Relaxed);
                        if let Ok(mut s) = slot.lock() {
                            *s = Some(GstFrame {
                                data: std::sync::Arc::new(data),
                                arrived_ns,
                                arrived_unix_ns,
                            });
                        }
                    }
                    Err(e) => log!(NAME, "a GStreamer frame was skipped: {e}"),
                }
                Ok(gst::FlowSuccess::Ok)
            })
            .build(),
    );
    Ok(pipeline)
}

impl Drop for GstSource {
    fn drop(&mut self) {
        let _ = self.pipeline.set_state(gst::State::Null);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against a naive per-pixel copy.
    #[test]
    fn padded_rows_are_packed() {
        let (w, h, stride) = (3usize, 2usize, 12usize);
        let data: Vec<u8> = (0..stride * h).map(|i| i as u8).collect();
        let mut naive = Vec::new();
        for y in 0..h {
            for x in 0..w * 3 {
                naive.push(data[y * stride + x]);
            }
        }
        assert_eq!(pack_rows(&data, stride, w * 3, h).unwrap(), naive);
        assert!(pack_rows(&data[..20], stride, w * 3, h).is_err());
        assert!(pack_rows(&data, 4, w * 3, h).is_err());
    }

    #[test]
    fn the_description_ends_in_rgb_at_the_camera_size() {
        let d = description("videotestsrc", Pixels::Rgb, 320, 240, 10.0);
        assert!(d.starts_with("videotestsrc ! videorate drop-only=true max-rate=10 ! "));
        assert!(d.contains("video/x-raw,format=RGB,width=320,height=240"));
        assert!(!description("videotestsrc", Pixels::Rgb, 320, 240, 0.0).contains("videorate"));
        let d = description("v4l2src", Pixels::DepthMm, 320, 240, 10.0);
        assert!(d.contains("videoscale method=nearest-neighbour ! video/x-raw,format=GRAY16_LE"));
    }
}
