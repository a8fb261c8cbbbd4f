//! The message contract between the sketchgrasp processes: service names, payload types, the
//! header every message carries, and how much shared memory each service gets.
//!
//! Every type here is `#[repr(C)]`, `ZeroCopySend`, has an explicit `type_name` and a fixed
//! capacity (no pointers, `Vec` or `String`): the same bytes are read by another process. The
//! layout tests at the bottom pin `size_of`/`align_of`, because a change here is a protocol
//! change for every service, the recorder and every recording.
//!
//! | service | payload | user header |
//! |---|---|---|
//! | [`names::CAMERA_FRAME`] | `[u8]`: RGB8 rows then depth `u16` mm (native endian), see [`frame_len`] | [`Header`] with [`FrameMeta`] |
//! | [`names::SKETCH_QUERY`] | [`SketchQuery`] | [`Header`] |
//! | [`names::SKETCH_FEATURES`] | `[f32]`: Fs, `tensor.channels` values | [`Header`] |
//! | [`names::IMAGE_FEATURES`] | `[f32]`: Fc, NHWC `V × tensor.height × tensor.width × tensor.channels`, V views back to back (the frame's; with the model's `inference.mirror` then the mirrored frame's), so V = payload length / `tensor.len()` | [`Header`] |
//! | [`names::GRASP_DETECTIONS`] | [`GraspDetections`] | [`Header`] |
//! | [`names::GRASP_COMMAND`] | [`GraspCommand`] | [`Header`] |
//! | [`names::GRASP_OUTCOME`] | [`GraspOutcome`] | [`Header`] |
//!
//! Every pub/sub service has an event service of the same name: publishers notify it after each
//! `send()`, subscribers wait on its listener (a subscriber cannot sit in a WaitSet).
//!
//! ```
//! use sketchgrasp_ipc_types::{Header, Stage, frame_len};
//! let mut h = Header::default();
//! h.stamp_mut(Stage::Camera).published_ns = 42;
//! assert_eq!(h.stamp(Stage::Camera).published_ns, 42);
//! assert_eq!(frame_len(4, 2), 4 * 2 * 3 + 4 * 2 * 2);
//! ```

use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

mod frame;
mod qos;
mod query;

pub use frame::*;
pub use qos::*;
pub use query::*;

/// Service names, relative: the runtime prefixes nothing, isolation comes from the iceoryx2
/// config prefix (`cfg.global.prefix`), one per run.
pub mod names {
    pub const CAMERA_FRAME: &str = "camera/frame";
    pub const SKETCH_QUERY: &str = "sketch/query";
    pub const SKETCH_FEATURES: &str = "sketch/features";
    pub const IMAGE_FEATURES: &str = "image/features";
    pub const GRASP_DETECTIONS: &str = "grasp/detections";
    pub const GRASP_COMMAND: &str = "grasp/command";
    pub const GRASP_OUTCOME: &str = "grasp/outcome";

    /// Every pub/sub service of the pipeline, in stage order.
    pub const ALL: [&str; 7] = [
        CAMERA_FRAME,
        SKETCH_QUERY,
        SKETCH_FEATURES,
        IMAGE_FEATURES,
        GRASP_DETECTIONS,
        GRASP_COMMAND,
        GRASP_OUTCOME,
    ];
}

/// Event service (no payload) on which a stage announces that it is (again) ready: a restarted
/// stage's peers re-deliver their history to it at once and the lock-step sketch source
/// re-triggers the frame the crash lost, instead of waiting for its frame timeout.
pub const GRAPH_READY: &str = "graph/ready";
/// Nodes of one run that may announce readiness / listen for it on [`GRAPH_READY`].
pub const GRAPH_MAX_NODES: usize = 16;

/// Event id a publisher notifies after `send()`.
pub const EVENT_SAMPLE: usize = 1;
/// Event id iceoryx2 emits when a notifier's process died (`notifier_dead_event`).
pub const EVENT_PEER_DEAD: usize = 2;
/// Largest event id in use.
pub const EVENT_ID_MAX: usize = 3;

/// The pipeline's stages, in order; the index into [`Header::stamps`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u32)]
pub enum Stage {
    Camera = 0,
    SketchSource = 1,
    SketchEncoder = 2,
    ImageEncoder = 3,
    GraspDetector = 4,
    GraspExecutor = 5,
}

pub const STAGE_COUNT: usize = 6;

impl Stage {
    pub const ALL: [Stage; STAGE_COUNT] = [
        Stage::Camera,
        Stage::SketchSource,
        Stage::SketchEncoder,
        Stage::ImageEncoder,
        Stage::GraspDetector,
        Stage::GraspExecutor,
    ];

    /// The stage name used in latency tables and JSON (`image_encoder`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Stage::Camera => "camera",
            Stage::SketchSource => "sketch_source",
            Stage::SketchEncoder => "sketch_encoder",
            Stage::ImageEncoder => "image_encoder",
            Stage::GraspDetector => "grasp_detector",
            Stage::GraspExecutor => "grasp_executor",
        }
    }
}

/// One stage's passage of a message: CLOCK_MONOTONIC nanoseconds (one clock for all processes
/// on the machine); 0 means the message did not pass this stage.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("sketchgrasp::StageStamp")]
pub struct StageStamp {
    /// The input arrived (taken from the subscriber).
    pub received_ns: u64,
    /// The stage's work finished (output written into the loaned sample).
    pub computed_ns: u64,
    /// `send()` returned.
    pub published_ns: u64,
}

/// Pinhole intrinsics of the colour camera, pixels; depth is registered to colour.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("sketchgrasp::Intrinsics")]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

/// What the camera saw: image size, intrinsics and source. Copied into every downstream header so
/// that the detector and the executor know the frame without opening it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("sketchgrasp::FrameMeta")]
pub struct FrameMeta {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// One of [`frame_source`].
    pub source: u32,
    /// 1 when depth is present (otherwise the depth plane is zeros).
    pub has_depth: u32,
    /// Synthetic source: the scene seed, so that a consumer can regenerate the ground truth.
    pub scene_seed: u64,
    /// Synthetic source: scene size asked of the world (may differ from the frame if scaled).
    pub scene_width: u32,
    pub scene_height: u32,
}

impl Intrinsics {
    /// From `[fx, fy, cx, cy]`.
    pub fn from_array([fx, fy, cx, cy]: [f32; 4]) -> Self {
        Self { fx, fy, cx, cy }
    }
}

impl FrameMeta {
    /// A rendered frame of the synthetic world, with depth: its size, pinhole `[fx, fy, cx,
    /// cy]`, and the seed and size of its scene, from which a consumer regenerates the ground
    /// truth (`Scene::generate`).
    pub fn synthetic(
        (width, height): (u32, u32),
        pinhole: [f32; 4],
        scene_seed: u64,
        (scene_width, scene_height): (u32, u32),
    ) -> Self {
        FrameMeta {
            width,
            height,
            intrinsics: Intrinsics::from_array(pinhole),
            source: frame_source::SYNTHETIC,
            has_depth: 1,
            scene_seed,
            scene_width,
            scene_height,
        }
    }
}

/// Shape of an f32 tensor payload, NHWC with N = 1 (`[f32]` services only).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("sketchgrasp::TensorMeta")]
pub struct TensorMeta {
    pub height: u32,
    pub width: u32,
    pub channels: u32,
    /// Input pixels per feature cell (16 for Fc; 0 for vectors).
    pub stride: u32,
}

impl TensorMeta {
    pub fn len(&self) -> usize {
        self.height as usize * self.width as usize * self.channels as usize
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Capacity of a category name in bytes (UTF-8, zero padded).
pub const CATEGORY_CAPACITY: usize = 32;

/// A fixed-capacity category name (`banana`), zero padded.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("sketchgrasp::Category")]
pub struct Category {
    pub bytes: [u8; CATEGORY_CAPACITY],
}

impl Default for Category {
    fn default() -> Self {
        Self {
            bytes: [0; CATEGORY_CAPACITY],
        }
    }
}

impl Category {
    /// `None` when the name does not fit (longer than [`CATEGORY_CAPACITY`] bytes) or holds NUL.
    pub fn new(name: &str) -> Option<Self> {
        if name.len() > CATEGORY_CAPACITY || name.contains('\0') {
            return None;
        }
        let mut c = Self::default();
        c.bytes[..name.len()].copy_from_slice(name.as_bytes());
        Some(c)
    }
    /// The name; a message with invalid UTF-8 reads as the empty string.
    pub fn as_str(&self) -> &str {
        let end = self
            .bytes
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(CATEGORY_CAPACITY);
        std::str::from_utf8(&self.bytes[..end]).unwrap_or("")
    }
    pub fn is_empty(&self) -> bool {
        self.bytes[0] == 0
    }
}

impl std::fmt::Debug for Category {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// The user header on every message of every service.
///
/// Latency is computed from these stamps alone: stage `s` took
/// `stamps[s].published_ns − stamps[s].received_ns`, the hop into it
/// `stamps[s].received_ns − stamps[s−1].published_ns`, end to end
/// `stamps[GraspExecutor].published_ns − stamps[Camera].computed_ns` (the capture).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("sketchgrasp::Header")]
pub struct Header {
    /// Frame sequence number, from 0, set by the camera (queries: the frame the query triggers
    /// in lock-step mode, else 0).
    pub seq: u64,
    /// The query this message belongs to: the sketch the frame was captured for, or the sketch
    /// the detections were computed with (0 = none yet).
    pub query_id: u64,
    /// Wall-clock capture time, nanoseconds since the Unix epoch (for recordings).
    pub capture_time_unix_ns: u64,
    pub stamps: [StageStamp; STAGE_COUNT],
    pub frame: FrameMeta,
    pub tensor: TensorMeta,
    /// The category the query's sketch depicts, when its source named one.
    pub category: Category,
}

impl Header {
    pub fn stamp(&self, stage: Stage) -> &StageStamp {
        &self.stamps[stage as usize]
    }
    pub fn stamp_mut(&mut self, stage: Stage) -> &mut StageStamp {
        &mut self.stamps[stage as usize]
    }
}

/// One oriented grasp rectangle in image pixels (see `sketchgrasp_model::grasp::Grasp`): centre,
/// opening `w`, jaw size `h`, `theta_deg ∈ [0, 180)` counter-clockwise on screen, score.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("sketchgrasp::GraspRect")]
pub struct GraspRect {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
    pub theta_deg: f32,
    pub score: f32,
}

// The shared-memory layout is its own `repr(C)` type; these are the only field-by-field copies.
impl From<GraspRect> for sketchgrasp_grasp::Grasp {
    fn from(g: GraspRect) -> Self {
        let GraspRect {
            x,
            y,
            w,
            h,
            theta_deg,
            score,
        } = g;
        Self {
            x,
            y,
            w,
            h,
            theta_deg,
            score,
        }
    }
}

impl From<sketchgrasp_grasp::Grasp> for GraspRect {
    fn from(g: sketchgrasp_grasp::Grasp) -> Self {
        let sketchgrasp_grasp::Grasp {
            x,
            y,
            w,
            h,
            theta_deg,
            score,
        } = g;
        Self {
            x,
            y,
            w,
            h,
            theta_deg,
            score,
        }
    }
}

/// Detections a message holds (the top-k of the detector).
pub const MAX_DETECTIONS: usize = 32;

/// The detector's top-k grasps for one frame, best first.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("sketchgrasp::GraspDetections")]
pub struct GraspDetections {
    pub count: u32,
    pub _reserved: u32,
    pub grasps: [GraspRect; MAX_DETECTIONS],
}

impl Default for GraspDetections {
    fn default() -> Self {
        Self {
            count: 0,
            _reserved: 0,
            grasps: [GraspRect::default(); MAX_DETECTIONS],
        }
    }
}

impl GraspDetections {
    /// The valid detections (an out-of-range count from a bad message is clamped).
    pub fn as_slice(&self) -> &[GraspRect] {
        &self.grasps[..(self.count as usize).min(MAX_DETECTIONS)]
    }
}

/// A grasp pose for the robot, in the robot base frame (metres, unit quaternion `xyzw`).
/// The tool frame: z along the approach (into the object), x along the closing axis.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("sketchgrasp::GraspCommand")]
pub struct GraspCommand {
    /// 1 when a grasp was planned; 0 when there was nothing to grasp (then the pose is zero).
    pub valid: u32,
    pub _reserved: u32,
    pub position_base_m: [f64; 3],
    pub orientation_base_xyzw: [f64; 4],
    /// Where the tool goes first: the grasp position backed off along the approach.
    pub pre_grasp_base_m: [f64; 3],
    pub approach_base: [f64; 3],
    /// Jaw opening at the grasp, metres.
    pub width_m: f64,
    /// The image grasp it came from.
    pub grasp: GraspRect,
}

/// A module of `u32` codes, each with the word that `name` gives for logs and JSON.
macro_rules! codes {
    ($(#[$doc:meta])* mod $module:ident {
        $($(#[$code_doc:meta])* $code:ident = $value:literal, $word:literal;)*
    }) => {
        $(#[$doc])*
        pub mod $module {
            $($(#[$code_doc])* pub const $code: u32 = $value;)*

            /// The code as a word, for logs and JSON ("unknown" for any other value).
            pub fn name(code: u32) -> &'static str {
                match code {
                    $($code => $word,)*
                    _ => "unknown",
                }
            }
        }
    };
}

codes! {
    /// Where a frame came from; decides whether the simulated robot can judge a grasp.
    mod frame_source {
        UNKNOWN = 0, "unknown";
        /// `Scene::generate(config, scene_seed)`: the executor can regenerate the ground truth.
        SYNTHETIC = 1, "synthetic";
        IMAGE_FOLDER = 2, "image folder";
        REPLAY = 3, "replay";
        /// A GStreamer pipeline: a webcam, an RTSP stream, a video file.
        GSTREAMER = 4, "gstreamer";
    }
}

codes! {
    /// How a grasp attempt ended.
    mod outcome_status {
        /// The grasp is on the sketched object at a valid angle (the world's judge).
        HIT = 1, "hit";
        /// The grasp was executed but missed the sketched object.
        MISS = 2, "miss";
        /// The detector found nothing.
        NO_GRASP = 3, "no grasp";
        /// The planner rejected the grasp (no depth, too wide, collision).
        REJECTED = 4, "rejected";
        /// Executed, but no ground truth to judge it by (real camera, image folder).
        UNJUDGED = 5, "unjudged";
    }
}

codes! {
    /// Where the executor took a frame's grasp depth from.
    mod depth_source {
        /// The frame's depth image (and the table plane fitted to it).
        FRAME = 0, "frame";
        /// No depth: the camera ray through the grasp's centre met the configured table plane,
        /// raised by the sketched category's typical height.
        PLANE = 1, "plane";
    }
}

/// The result of executing (or declining) the top grasp of one frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("sketchgrasp::GraspOutcome")]
pub struct GraspOutcome {
    /// One of [`outcome_status`].
    pub status: u32,
    /// 1 when `grasp` holds the executed grasp.
    pub has_grasp: u32,
    pub grasp: GraspRect,
    pub width_m: f32,
    /// The category of the object the grasp landed on, when the judge knows it.
    pub grasped_category: Category,
    /// One of [`depth_source`] (a `u32` like the other fields: no padding in the layout).
    pub depth_source: u32,
}

/// Feature channels the services size their shared memory for by default (ResNet-50 Fc).
pub const DEFAULT_FEATURE_CHANNELS: usize = 1024;

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    #[test]
    fn layouts_are_pinned() {
        assert_eq!((size_of::<StageStamp>(), align_of::<StageStamp>()), (24, 8));
        assert_eq!((size_of::<Intrinsics>(), align_of::<Intrinsics>()), (16, 4));
        assert_eq!((size_of::<FrameMeta>(), align_of::<FrameMeta>()), (48, 8));
        assert_eq!((size_of::<TensorMeta>(), align_of::<TensorMeta>()), (16, 4));
        assert_eq!((size_of::<Category>(), align_of::<Category>()), (32, 1));
        assert_eq!(
            (size_of::<Header>(), align_of::<Header>()),
            (24 + 6 * 24 + 48 + 16 + 32, 8)
        );
        assert_eq!((size_of::<GraspRect>(), align_of::<GraspRect>()), (24, 4));
        assert_eq!(
            (size_of::<GraspDetections>(), align_of::<GraspDetections>()),
            (8 + 32 * 24, 4)
        );
        assert_eq!(
            (size_of::<GraspCommand>(), align_of::<GraspCommand>()),
            (8 + 14 * 8 + 24, 8)
        );
        assert_eq!(
            (size_of::<GraspOutcome>(), align_of::<GraspOutcome>()),
            (72, 4)
        );
        assert_eq!(
            (size_of::<SketchQuery>(), align_of::<SketchQuery>()),
            (8 + 32 + 8 + 4 * QUERY_MAX_STROKES + 8 * QUERY_MAX_POINTS, 8)
        );
    }

    #[test]
    fn type_names_are_explicit() {
        // SAFETY: `type_name` only returns the name; the layouts are checked above.
        unsafe {
            assert_eq!(<Header as ZeroCopySend>::type_name(), "sketchgrasp::Header");
            assert_eq!(
                <SketchQuery as ZeroCopySend>::type_name(),
                "sketchgrasp::SketchQuery"
            );
            assert_eq!(
                <GraspDetections as ZeroCopySend>::type_name(),
                "sketchgrasp::GraspDetections"
            );
            assert_eq!(
                <GraspCommand as ZeroCopySend>::type_name(),
                "sketchgrasp::GraspCommand"
            );
            assert_eq!(
                <GraspOutcome as ZeroCopySend>::type_name(),
                "sketchgrasp::GraspOutcome"
            );
        }
    }

    #[test]
    fn category_round_trips_and_rejects_overlong_names() {
        assert_eq!(Category::new("banana").unwrap().as_str(), "banana");
        assert!(Category::new(&"x".repeat(CATEGORY_CAPACITY + 1)).is_none());
        assert_eq!(
            Category::new(&"y".repeat(CATEGORY_CAPACITY))
                .unwrap()
                .as_str()
                .len(),
            32
        );
        assert!(Category::default().is_empty());
        let mut bad = Category::default();
        bad.bytes[0] = 0xff;
        assert_eq!(bad.as_str(), "");
    }

    #[test]
    fn query_round_trips_and_checks_untrusted_counts() {
        let a: &[[f32; 2]] = &[[0.0, 0.0], [1.0, 2.0]];
        let b: &[[f32; 2]] = &[[5.0, 5.0]];
        let q = SketchQuery::from_strokes(7, Category::new("cup").unwrap(), [a, b]).unwrap();
        assert_eq!(q.strokes().unwrap(), vec![a, b]);
        let mut bad = q;
        bad.stroke_ends[1] = 1;
        assert_eq!(
            bad.strokes().unwrap_err(),
            QueryError::BadStrokeEnd {
                stroke: 1,
                end: 1,
                count: 3
            }
        );
        bad.stroke_count = u32::MAX;
        assert!(matches!(bad.strokes(), Err(QueryError::BadCounts { .. })));
        let long = vec![[0.0f32; 2]; QUERY_MAX_POINTS + 1];
        assert_eq!(
            SketchQuery::from_strokes(1, Category::default(), [long.as_slice()]).unwrap_err(),
            QueryError::TooManyPoints(QUERY_MAX_POINTS + 1)
        );
        // The whole sketch's size is named, not the count where it crossed the limit.
        let dot: &[[f32; 2]] = &[[1.0, 1.0]];
        let many = vec![dot; 10_000];
        assert_eq!(
            SketchQuery::from_strokes(1, Category::default(), many).unwrap_err(),
            QueryError::TooManyStrokes(10_000)
        );
        let half = vec![[0.0f32; 2]; QUERY_MAX_POINTS / 2 + 1];
        let three = [half.as_slice(), half.as_slice(), half.as_slice()];
        assert_eq!(
            SketchQuery::from_strokes(1, Category::default(), three).unwrap_err(),
            QueryError::TooManyPoints(3 * (QUERY_MAX_POINTS / 2 + 1))
        );
    }

    #[test]
    fn frame_split_checks_the_size() {
        let mut buf = vec![0u16; frame_len(4, 2) / 2];
        // SAFETY: a u16 buffer viewed as bytes; u8 has no alignment or validity requirement.
        let bytes = unsafe { buf.align_to_mut::<u8>().1 };
        let (rgb, depth) = split_frame_mut(bytes, 4, 2).unwrap();
        assert_eq!((rgb.len(), depth.len()), (24, 8));
        depth[7] = 1234;
        let (_, depth) = split_frame(bytes, 4, 2).unwrap();
        assert_eq!(depth[7], 1234);
        let err = split_frame(&bytes[..10], 4, 2).unwrap_err();
        assert_eq!(err.expected, 40);
        assert!(err.to_string().contains("4×2"), "{err}");
    }

    #[test]
    fn every_service_is_sized_and_big_services_stay_small() {
        for name in names::ALL {
            let q = qos(name).unwrap();
            assert!(q.max_subscribers >= 3, "{name}: room for a recorder");
        }
        // The megabyte-sized services stay below the 34 slots of the iceoryx2 defaults.
        for name in [names::CAMERA_FRAME, names::IMAGE_FEATURES] {
            let q = qos(name).unwrap();
            assert!(q.slots_per_publisher() < 34, "{name}: {q:?}");
        }
        assert!(!qos(names::GRASP_COMMAND).unwrap().safe_overflow);
        assert!(qos(names::IMAGE_FEATURES).unwrap().safe_overflow);
        assert!(qos("other").is_none());
    }
}
