//! `sketchgrasp train`: the command lives in `sketchgrasp-train` (so the training binary builds on
//! its own); this module only re-exports it.

pub use sketchgrasp_train::cli::{run, Args};
