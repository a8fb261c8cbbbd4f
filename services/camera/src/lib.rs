//! The camera process: the pipeline's frame source. It publishes `camera/frame` (RGB8 + depth in
//! millimetres, with intrinsics in the header), from the synthetic world, a folder of images, or
//! a GStreamer pipeline (webcam, RTSP stream, video file; cargo feature `gstreamer`). Intrinsics
//! of real images come from a calibration file ([`calib`]).
//!
//! Pacing: free-running at `--fps`, or `--lockstep`, where each `sketch/query` message triggers
//! the frame whose sequence number it carries (the sketch source paces a closed loop one frame
//! at a time, so a demo neither drops nor races frames). Every frame is tagged with the query
//! that was current when it was captured; a synthetic scene is chosen to contain the sketched
//! category, so the simulated robot always has something to find.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use sketchgrasp_ipc_types::{
    frame_len, frame_source, names, split_frame_mut, Category, FrameMeta, Header, Intrinsics,
    SketchQuery, Stage,
};
use sketchgrasp_service_runtime::{
    log, now_ns, unix_now_ns, CommonArgs, Flow, Runtime, StampExt, Wake,
};
use sketchgrasp_world::{Scene, SceneConfig};

pub mod calib;
#[cfg(feature = "gstreamer")]
pub mod gst;

const NAME: &str = "camera";

#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Source {
    #[default]
    Synthetic,
    Folder,
    /// A GStreamer pipeline (`--pipeline`); needs the `gstreamer` cargo feature.
    Gst,
}

/// Where frames come from: the camera's options that `demo` and `station` take too.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct SourceArgs {
    #[arg(long, value_enum, default_value = "synthetic")]
    pub source: Source,
    /// Folder of PNG/JPEG images (`--source folder`), published in name order, looping.
    #[arg(long, value_name = "DIR")]
    pub folder: Option<PathBuf>,
    /// GStreamer pipeline for `--source gst`, up to its last element: the camera appends the
    /// conversion to RGB at the frame size and an appsink. E.g. `v4l2src device=/dev/video0`,
    /// `filesrc location=clip.mkv ! decodebin`, `rtspsrc location=rtsp://host/stream ! decodebin`.
    #[arg(long, value_name = "PIPELINE")]
    pub pipeline: Option<String>,
    /// GStreamer pipeline of the depth stream that goes with `--pipeline` (16-bit millimetres,
    /// e.g. a depth camera's plugin); its newest frame is published with each colour frame.
    /// Without it frames have no depth and the executor grasps on the table plane.
    #[arg(long, value_name = "PIPELINE")]
    pub depth_pipeline: Option<String>,
    /// Calibration of the real camera (ROS camera_info or OpenCV YAML) for folder and GStreamer
    /// frames; without it, RealSense-like intrinsics for the frame size.
    #[arg(long, value_name = "FILE.yaml")]
    pub calib: Option<PathBuf>,
}

impl SourceArgs {
    /// These options as camera arguments (paths made absolute: the graph may run elsewhere).
    pub fn to_argv(&self) -> Vec<String> {
        let abs = |p: &Path| {
            std::path::absolute(p)
                .unwrap_or_else(|_| p.to_path_buf())
                .display()
                .to_string()
        };
        // The default source is left out, so a synthetic graph's file reads as before.
        let mut argv: Vec<String> = match self.source {
            Source::Synthetic => vec![],
            Source::Folder => vec!["--source".into(), "folder".into()],
            Source::Gst => vec!["--source".into(), "gst".into()],
        };
        if let Some(f) = &self.folder {
            argv.extend(["--folder".into(), abs(f)]);
        }
        if let Some(p) = &self.pipeline {
            argv.extend(["--pipeline".into(), p.clone()]);
        }
        if let Some(p) = &self.depth_pipeline {
            argv.extend(["--depth-pipeline".into(), p.clone()]);
        }
        if let Some(c) = &self.calib {
            argv.extend(["--calib".into(), abs(c)]);
        }
        argv
    }

    /// The options a source needs, checked before a graph is started for it; the calibration
    /// file, when given, read.
    pub fn validate(&self) -> anyhow::Result<Option<calib::Calibration>> {
        match self.source {
            Source::Folder if self.folder.is_none() => bail!("--source folder needs --folder DIR"),
            Source::Gst if self.pipeline.is_none() => {
                bail!("--source gst needs --pipeline '...' (e.g. 'v4l2src device=/dev/video0')")
            }
            Source::Gst if !cfg!(feature = "gstreamer") => bail!(
                "this build has no GStreamer support: build with `--features gstreamer` (docs/cameras.md)"
            ),
            Source::Synthetic | Source::Folder if self.depth_pipeline.is_some() => {
                bail!("--depth-pipeline goes with --source gst")
            }
            _ => {}
        }
        Ok(match &self.calib {
            Some(c) => Some(calib::load(c)?),
            None => None,
        })
    }
}

#[derive(clap::Parser, Clone, Debug)]
#[command(name = "sketchgrasp-camera", about = "Publishes camera/frame")]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub source: SourceArgs,
    /// Frame width (synthetic scenes are rendered at this size; folder images must match it;
    /// GStreamer frames are scaled to it).
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Base seed of the synthetic scenes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Free-running frame rate (a GStreamer source's frames above it are dropped).
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Seconds a GStreamer pipeline may take to its first frame before the camera gives up.
    #[arg(long, default_value_t = 10.0)]
    pub first_frame_timeout_s: f64,
    /// Publish one frame per `sketch/query` message instead of at `--fps`.
    #[arg(long)]
    pub lockstep: bool,
    /// Stop after this many frames (0: run until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
}

/// How often a GStreamer source is polled for its newest frame.
const GST_POLL: Duration = Duration::from_millis(2);

/// Scenes tried per frame to find one that contains the sketched category.
const SCENE_TRIES: u64 = 64;

enum FrameSource {
    Synthetic(SceneConfig),
    Folder(Vec<PathBuf>),
    #[cfg(feature = "gstreamer")]
    Gst(std::cell::RefCell<GstState>),
}

/// A GStreamer source and the newest frame it gave (a lock-step query takes the newest frame,
/// even one published before).
#[cfg(feature = "gstreamer")]
struct GstState {
    source: gst::GstSource,
    newest: Option<gst::GstFrame>,
    depth: Option<gst::GstSource>,
    newest_depth: Option<gst::GstFrame>,
}

/// A captured frame's depth.
enum Depth {
    /// None measured: the frame's depth is zero and `has_depth` is 0.
    Missing,
    Mm(Vec<u16>),
    /// A GStreamer depth stream's newest image: 16-bit little-endian millimetres.
    #[cfg(feature = "gstreamer")]
    MmLe(Arc<Vec<u8>>),
}

impl Depth {
    fn write_into(&self, out: &mut [u16]) {
        match self {
            Depth::Missing => out.fill(0),
            Depth::Mm(d) => out.copy_from_slice(d),
            #[cfg(feature = "gstreamer")]
            Depth::MmLe(bytes) => {
                for (o, b) in out.iter_mut().zip(bytes.chunks_exact(2)) {
                    *o = u16::from_le_bytes([b[0], b[1]]);
                }
            }
        }
    }
}

/// One captured frame before it goes into shared memory, where it is copied once.
struct Captured {
    /// Shared with a GStreamer source's newest frame (a lock-step query may take it again).
    rgb: Arc<Vec<u8>>,
    depth: Depth,
    meta: FrameMeta,
    /// When a real camera's frame arrived (monotonic, wall clock): its capture time.
    arrived: Option<(u64, u64)>,
}

impl FrameSource {
    /// The source of `args` (checked by [`SourceArgs::validate`] first).
    fn new(args: &Args) -> anyhow::Result<Self> {
        match args.source.source {
            Source::Synthetic => {
                let config = SceneConfig::with_size(args.width, args.height);
                config.validate().context("scene size")?;
                Ok(Self::Synthetic(config))
            }
            Source::Folder => {
                let dir = args
                    .source
                    .folder
                    .as_ref()
                    .context("--source folder needs --folder DIR")?;
                let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
                    .with_context(|| format!("cannot read image folder {}", dir.display()))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| is_image(p))
                    .collect();
                files.sort();
                if files.is_empty() {
                    bail!("image folder {} has no .png/.jpg files", dir.display());
                }
                Ok(Self::Folder(files))
            }
            #[cfg(feature = "gstreamer")]
            Source::Gst => {
                let pipeline = args.source.pipeline.as_deref().unwrap_or_default();
                let timeout = Duration::try_from_secs_f64(args.first_frame_timeout_s)
                    .context("--first-frame-timeout-s must be a positive number of seconds")?;
                let start = |pipeline: &str, pixels| {
                    gst::GstSource::start(
                        pipeline,
                        pixels,
                        args.width,
                        args.height,
                        args.fps,
                        timeout,
                    )
                };
                let source = start(pipeline, gst::Pixels::Rgb)?;
                let depth = match &args.source.depth_pipeline {
                    Some(p) => Some(start(p, gst::Pixels::DepthMm).context("the depth stream")?),
                    None => None,
                };
                Ok(Self::Gst(std::cell::RefCell::new(GstState {
                    source,
                    newest: None,
                    depth,
                    newest_depth: None,
                })))
            }
            #[cfg(not(feature = "gstreamer"))]
            Source::Gst => unreachable!("validate refuses --source gst without the feature"),
        }
    }

    /// The intrinsics of a real camera's frames: the calibration's, else RealSense-like ones.
    fn real_intrinsics(args: &Args, calib: Option<&calib::Calibration>) -> Intrinsics {
        match calib {
            Some(c) => c.intrinsics_at(args.width, args.height),
            None => Intrinsics::from_array(
                sketchgrasp_world::Intrinsics::realsense_like(args.width, args.height).pinhole(),
            ),
        }
    }

    /// A real camera's frame: RGB, no depth.
    fn real_frame(args: &Args, rgb: Arc<Vec<u8>>, source: u32, intrinsics: Intrinsics) -> Captured {
        Captured {
            meta: FrameMeta {
                width: args.width,
                height: args.height,
                intrinsics,
                source,
                has_depth: 0,
                ..FrameMeta::default()
            },
            depth: Depth::Missing,
            rgb,
            arrived: None,
        }
    }

    /// The frame to publish now, or `None` when a GStreamer source has none yet.
    fn capture(
        &self,
        args: &Args,
        seq: u64,
        category: &Category,
        intrinsics: &Intrinsics,
    ) -> anyhow::Result<Option<Captured>> {
        match self {
            Self::Synthetic(config) => {
                let wanted = sketchgrasp_world::Category::from_name(category.as_str()).ok();
                let mut chosen = None;
                for k in 0..SCENE_TRIES {
                    let seed = args
                        .seed
                        .wrapping_mul(1_000_003)
                        .wrapping_add(seq * SCENE_TRIES + k);
                    let scene = Scene::generate(config, seed)?;
                    let ok = match wanted {
                        Some(c) => scene.instances_of(c).any(|i| i.visible_pixels > 0),
                        None => true,
                    };
                    if ok || k + 1 == SCENE_TRIES {
                        if !ok {
                            log!(
                                NAME,
                                "frame {seq}: no scene with a {category:?} in {SCENE_TRIES} tries"
                            );
                        }
                        chosen = Some(scene);
                        break;
                    }
                }
                let scene = chosen.expect("the loop always picks a scene");
                Ok(Some(Captured {
                    meta: FrameMeta::synthetic(
                        (scene.width, scene.height),
                        scene.intrinsics.pinhole(),
                        scene.seed,
                        (config.width, config.height),
                    ),
                    rgb: Arc::new(scene.rgb),
                    depth: Depth::Mm(scene.depth_mm),
                    arrived: None,
                }))
            }
            Self::Folder(files) => {
                let path = &files[(seq % files.len() as u64) as usize];
                let img = image::open(path)
                    .with_context(|| format!("cannot read image {}", path.display()))?
                    .to_rgb8();
                if img.width() != args.width || img.height() != args.height {
                    bail!(
                        "image {} is {}x{}, the camera publishes {}x{}",
                        path.display(),
                        img.width(),
                        img.height(),
                        args.width,
                        args.height
                    );
                }
                Ok(Some(Self::real_frame(
                    args,
                    Arc::new(img.into_raw()),
                    frame_source::IMAGE_FOLDER,
                    *intrinsics,
                )))
            }
            #[cfg(feature = "gstreamer")]
            Self::Gst(state) => {
                let state = &mut *state.borrow_mut();
                if let Some(f) = state.source.poll() {
                    state.newest = Some(f);
                }
                if let Some(f) = state.depth.as_mut().and_then(gst::GstSource::poll) {
                    state.newest_depth = Some(f);
                }
                let Some(f) = &state.newest else {
                    return Ok(None);
                };
                let rgb = Arc::clone(&f.data);
                let mut c = Self::real_frame(args, rgb, frame_source::GSTREAMER, *intrinsics);
                c.arrived = Some((f.arrived_ns, f.arrived_unix_ns));
                if let Some(d) = &state.newest_depth {
                    c.depth = Depth::MmLe(Arc::clone(&d.data));
                    c.meta.has_depth = 1;
                }
                Ok(Some(c))
            }
        }
    }
}

fn is_image(p: &Path) -> bool {
    matches!(
        p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()),
        Some(ref e) if e == "png" || e == "jpg" || e == "jpeg"
    )
}

/// The query the next frame is captured for.
#[derive(Clone, Copy, Default)]
struct CurrentQuery {
    id: u64,
    category: Category,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // Any size: the image encoder resizes frames to the network's input.
    if args.width == 0 || args.height == 0 {
        bail!(
            "frame size {}x{}: both sides must be positive",
            args.width,
            args.height
        );
    }
    let calib = args.source.validate()?;
    let source = FrameSource::new(&args)?;
    let rt = Runtime::new(&args.common.prefix, args.common.node_name(NAME))?;
    let len = frame_len(args.width as usize, args.height as usize);
    let frames = rt.slice_output::<u8>(names::CAMERA_FRAME, len)?;
    let queries = rt.input::<SketchQuery>(names::SKETCH_QUERY)?;
    log!(
        NAME,
        "camera ready ({}x{}, {:?})",
        args.width,
        args.height,
        args.source.source
    );

    let intrinsics = FrameSource::real_intrinsics(&args, calib.as_ref());
    let mut query = CurrentQuery::default();
    let mut seq = 0u64;
    // The last real frame published, by its arrival: a free-running GStreamer camera publishes
    // each frame once.
    let mut last_arrival = None;
    let mut publish =
        |seq: u64, query: CurrentQuery, trigger_ns: u64, once: bool| -> anyhow::Result<bool> {
            let Some(frame) = source.capture(&args, seq, &query.category, &intrinsics)? else {
                return Ok(false);
            };
            if once && frame.arrived.is_some() && frame.arrived == last_arrival {
                return Ok(false);
            }
            last_arrival = frame.arrived;
            let sample = frames.publisher.loan_slice_uninit(len)?;
            // SAFETY: u8 has no invalid bit patterns and the slot is mapped, initialised memory
            // (zero-filled at creation, or an earlier frame); every byte is overwritten below.
            let mut sample = unsafe { sample.assume_init() };
            let (rgb, depth) = split_frame_mut(
                sample.payload_mut(),
                args.width as usize,
                args.height as usize,
            )?;
            rgb.copy_from_slice(&frame.rgb);
            frame.depth.write_into(depth);
            // A real camera's frame was captured when it arrived; a rendered one when asked for.
            let (received_ns, capture_unix_ns) =
                frame.arrived.unwrap_or((trigger_ns, unix_now_ns()));
            let h: &mut Header = sample.user_header_mut();
            *h = Header {
                seq,
                query_id: query.id,
                capture_time_unix_ns: capture_unix_ns,
                frame: frame.meta,
                category: query.category,
                ..Header::default()
            };
            h.mark_stage(Stage::Camera, received_ns);
            sample.send()?;
            frames.notify()?;
            Ok(true)
        };

    // A GStreamer source is polled (its bus, its newest frame) every 2 ms; it paces itself.
    let streaming = args.source.source == Source::Gst;
    let interval = if streaming {
        Some(GST_POLL)
    } else {
        (!args.lockstep && args.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / args.fps))
    };
    let mut failure = None;
    // Peers re-deliver their history to this (re)started stage; see Runtime::announce_ready.
    rt.announce_ready();
    rt.run(&[queries.wait()], interval, |wake| {
        match wake {
            Wake::Input(_) => loop {
                let sample = match queries.subscriber.receive() {
                    Ok(Some(s)) => s,
                    Ok(None) => break,
                    Err(e) => {
                        log!(NAME, "receiving a query failed: {e:?}");
                        break;
                    }
                };
                let t = now_ns();
                let q = sample.payload();
                query = CurrentQuery {
                    id: q.query_id,
                    category: q.category,
                };
                if args.lockstep {
                    seq = sample.user_header().seq;
                    match publish(seq, query, t, false) {
                        Ok(true) => {}
                        Ok(false) => log!(NAME, "frame {seq}: no frame from the source yet"),
                        Err(e) => log!(NAME, "frame {seq} failed: {e:#}"),
                    }
                    seq += 1;
                    if args.frames > 0 && seq >= args.frames {
                        return Flow::Stop;
                    }
                }
            },
            Wake::Tick if streaming && args.lockstep => {
                // Keeps the newest frame and the bus handled; queries publish.
                if let Err(e) = source.capture(&args, seq, &query.category, &intrinsics) {
                    log!(NAME, "frame {seq} failed: {e:#}");
                }
            }
            Wake::Tick => {
                match publish(seq, query, now_ns(), true) {
                    Ok(true) => {}
                    Ok(false) => return Flow::Continue,
                    Err(e) => {
                        log!(NAME, "frame {seq} failed: {e:#}");
                        if args.source.source == Source::Folder && seq == 0 {
                            failure = Some(e);
                            return Flow::Stop;
                        }
                    }
                }
                seq += 1;
                if args.frames > 0 && seq >= args.frames {
                    return Flow::Stop;
                }
            }
            Wake::PeerDied(_) | Wake::Deadline(_) | Wake::PeerReady => {}
        }
        Flow::Continue
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    log!(NAME, "stopped after {seq} frames");
    Ok(())
}
