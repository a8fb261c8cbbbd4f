//! The camera process: the pipeline's frame source. It publishes `camera/frame` (RGB8 + depth in
//! millimetres, with intrinsics in the header), from the synthetic world or from a folder of
//! images.
//!
//! Pacing: free-running at `--fps`, or `--lockstep`, where each `sketch/query` message triggers
//! the frame whose sequence number it carries (the sketch source paces a closed loop one frame
//! at a time, so a demo neither drops nor races frames). Every frame is tagged with the query
//! that was current when it was captured; a synthetic scene is chosen to contain the sketched
//! category, so the simulated robot always has something to find.

use std::path::{Path, PathBuf};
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

const NAME: &str = "camera";

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    Synthetic,
    Folder,
}

#[derive(clap::Parser, Clone, Debug)]
#[command(name = "sketchgrasp-camera", about = "Publishes camera/frame")]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long, value_enum, default_value = "synthetic")]
    pub source: Source,
    /// Frame width (synthetic scenes are rendered at this size; folder images must match it).
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Base seed of the synthetic scenes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Folder of PNG/JPEG images (`--source folder`), published in name order, looping.
    #[arg(long)]
    pub folder: Option<PathBuf>,
    /// Free-running frame rate.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Publish one frame per `sketch/query` message instead of at `--fps`.
    #[arg(long)]
    pub lockstep: bool,
    /// Stop after this many frames (0: run until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
}

/// Scenes tried per frame to find one that contains the sketched category.
const SCENE_TRIES: u64 = 64;

enum FrameSource {
    Synthetic(SceneConfig),
    Folder(Vec<PathBuf>),
}

/// One captured frame before it goes into shared memory.
struct Captured {
    rgb: Vec<u8>,
    depth_mm: Vec<u16>,
    meta: FrameMeta,
}

impl FrameSource {
    fn new(args: &Args) -> anyhow::Result<Self> {
        match args.source {
            Source::Synthetic => {
                let config = SceneConfig::with_size(args.width, args.height);
                config.validate().context("scene size")?;
                Ok(Self::Synthetic(config))
            }
            Source::Folder => {
                let dir = args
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
        }
    }

    fn capture(&self, args: &Args, seq: u64, category: &Category) -> anyhow::Result<Captured> {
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
                let k = scene.intrinsics;
                Ok(Captured {
                    meta: FrameMeta {
                        width: scene.width,
                        height: scene.height,
                        intrinsics: Intrinsics {
                            fx: k.fx,
                            fy: k.fy,
                            cx: k.cx,
                            cy: k.cy,
                        },
                        source: frame_source::SYNTHETIC,
                        has_depth: 1,
                        scene_seed: scene.seed,
                        scene_width: config.width,
                        scene_height: config.height,
                    },
                    rgb: scene.rgb,
                    depth_mm: scene.depth_mm,
                })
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
                let k = sketchgrasp_world::Intrinsics::realsense_like(args.width, args.height);
                Ok(Captured {
                    meta: FrameMeta {
                        width: args.width,
                        height: args.height,
                        intrinsics: Intrinsics {
                            fx: k.fx,
                            fy: k.fy,
                            cx: k.cx,
                            cy: k.cy,
                        },
                        source: frame_source::IMAGE_FOLDER,
                        has_depth: 0,
                        ..FrameMeta::default()
                    },
                    depth_mm: vec![0; (args.width * args.height) as usize],
                    rgb: img.into_raw(),
                })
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
        args.source
    );

    let mut query = CurrentQuery::default();
    let mut seq = 0u64;
    let publish = |seq: u64, query: CurrentQuery, trigger_ns: u64| -> anyhow::Result<()> {
        let frame = source.capture(&args, seq, &query.category)?;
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
        depth.copy_from_slice(&frame.depth_mm);
        let h: &mut Header = sample.user_header_mut();
        *h = Header {
            seq,
            query_id: query.id,
            capture_time_unix_ns: unix_now_ns(),
            frame: frame.meta,
            category: query.category,
            ..Header::default()
        };
        h.mark_stage(Stage::Camera, trigger_ns);
        sample.send()?;
        frames.notify()?;
        Ok(())
    };

    let interval =
        (!args.lockstep && args.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / args.fps));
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
                    if let Err(e) = publish(seq, query, t) {
                        log!(NAME, "frame {seq} failed: {e:#}");
                    }
                    seq += 1;
                    if args.frames > 0 && seq >= args.frames {
                        return Flow::Stop;
                    }
                }
            },
            Wake::Tick => {
                if let Err(e) = publish(seq, query, now_ns()) {
                    log!(NAME, "frame {seq} failed: {e:#}");
                    if matches!(source, FrameSource::Folder(_)) && seq == 0 {
                        failure = Some(e);
                        return Flow::Stop;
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
