//! Sketch input and the sketch encoder: from a person's strokes to Fs, the 1024-vector that
//! conditions the grasp detector on what was drawn.
//!
//! - [`formats`]: QuickDraw ndjson (raw and simplified), QuickDraw `.bin`, our stroke JSON; files of
//!   many sketches, with bad records reported and skipped.
//! - [`mod@preprocess`]: align/scale to 0-255, RDP, the node cap, normalisation, the stroke graph
//!   ([`StrokeGraph`], the shared input of the runtime and training).
//! - [`gcn`]: the paper's EdgeConv GCN on faer, with its literal reference.
//! - [`image_encoder`]: the paper's image variant (raster → ResNet trunk → pool → linear).
//! - [`raster`]: anti-aliased rasterising, and pictures of what the encoder sees.
//!
//! ```
//! use sketchgrasp_sketch::{formats, preprocess, GraphSketchEncoder, PreprocessConfig};
//! use sketchgrasp_model::config::ModelConfig;
//!
//! let line = r#"{"word": "knife", "drawing": [[[0, 100, 255], [10, 12, 10]], [[0, 40], [0, 0]]]}"#;
//! let file = formats::parse_text(line, formats::Format::Auto);
//! let config = ModelConfig::paper();
//! let graph = preprocess(&file.sketches[0], &PreprocessConfig::from(&config.sketch)).unwrap();
//! let encoder = GraphSketchEncoder::random(&config.sketch, config.feature_channels(), 1);
//! let fs = encoder.encode(&graph).unwrap();
//! assert_eq!(fs.len(), 1024);
//! ```

pub mod formats;
pub mod gcn;
pub mod image_encoder;
pub mod preprocess;
pub mod raster;
pub mod types;

pub use formats::{load_file, load_one, Format, LoadError, Selector, SketchFile};
pub use gcn::{GraphError, GraphSketchEncoder};
pub use image_encoder::{ImageEncodeError, ImageSketchEncoder};
pub use preprocess::{preprocess, PreprocessConfig, StrokeGraph};
pub use types::{CoordRange, RecordError, RecordLocation, Sketch, SketchError, Stroke};
