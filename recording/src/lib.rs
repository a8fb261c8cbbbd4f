//! Recording, reading and replaying the sketchgrasp streams as MCAP files.
//!
//! The recorder service subscribes to the pipeline's services and hands each sample to
//! [`writer::McapWriter`] through the encoders in [`schemas`]; `sketchgrasp info` and replay open
//! files with [`reader::Recording`]. Images, calibration, grasp overlays and logs are Foxglove
//! well-known schemas, so recordings open in Foxglove; the rest is JSON with JSON Schemas of ours.
//!
//! ```
//! use sketchgrasp_recording::model::{Header, SketchQuery};
//! use sketchgrasp_recording::{reader::Recording, schemas, writer::{McapWriter, WriterOptions}};
//!
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("run.mcap");
//! let mut w = McapWriter::create(&path, WriterOptions::default()).unwrap();
//! let query = SketchQuery { header: Header::default(), strokes: vec![vec![[0.0, 0.0], [9.0, 4.0]]], word: None };
//! w.write(&schemas::encode_query(&query), 1_000, 1_000).unwrap();
//! w.finish().unwrap();
//!
//! let rec = Recording::open(&path).unwrap();
//! assert_eq!(rec.info().message_count, 1);
//! ```

mod base64;
pub mod convert;
pub mod model;
pub mod reader;
pub mod replay;
pub mod schemas;
pub mod stats;
pub mod walk;
pub mod writer;
