//! The synthetic world and the paper's evaluation: what the network is trained and judged on.
//!
//! - [`Scene::generate`]: a deterministic, procedurally rendered RGB-D table-top scene (tilted
//!   pinhole camera, 1-6 objects of the paper's robot categories) with instance masks and
//!   ground-truth grasp rectangles. Training draws thousands of them in memory; the camera service
//!   publishes them; the simulated robot judges grasps against them with [`is_correct`].
//! - [`generate_sketch`]: freehand-style sketches per category on QuickDraw's 0-255 scale, with
//!   disjoint train / testA / testB sets, and a QuickDraw ndjson writer.
//! - [`human_sketches`]: real Quick, Draw! sketches of the eight categories in a fixed train /
//!   validation / testA / testB split, the 18 pretraining categories, and [`SketchAugment`].
//! - Loaders: VMRD ([`vmrd`]), GraspNet-1Billion rectangles ([`graspnet`]), Cornell ([`cornell`]).
//! - Metrics ([`metrics`]): rotated-rectangle Jaccard, the paper's correctness rule, P@k and R@k.
//!
//! ```
//! use sketchgrasp_world::{Category, Scene, SceneConfig, is_correct};
//! let scene = Scene::generate(&SceneConfig::with_size(320, 240), 7).unwrap();
//! let first = &scene.instances[0];
//! if let Some(g) = first.grasps.first() {
//!     assert!(is_correct(g, &scene, first.category));
//! }
//! ```

pub mod augment;
pub mod camera;
pub mod category;
pub mod cornell;
pub mod dataset;
pub mod draw;
pub mod eval;
pub mod graspnet;
pub mod human;
pub mod metrics;
mod noise;
pub mod scene;
mod shapes;
pub mod sketches;
pub mod vmrd;

pub use augment::SketchAugment;
pub use camera::{CameraPose, Intrinsics};
pub use category::{Category, UnknownCategory};
pub use human::{human_sketches, pretrain_sketches, HumanSketch, HumanSplit};
pub use metrics::{grasp_matches, is_correct, jaccard, Metrics};
pub use scene::{Instance, Scene, SceneConfig, SceneError, TableGrasp};
pub use sketches::{generate_sketch, SketchSplit, Strokes};

/// A dataset file could not be read or is malformed; names the file (and the line where known).
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}:{line}: {message}")]
    Parse {
        file: String,
        line: usize,
        message: String,
    },
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
    #[error("{file}: missing {what}")]
    Missing { file: String, what: String },
}
