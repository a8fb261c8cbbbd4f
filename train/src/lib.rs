//! Training of the sketch-conditioned grasp network with candle (CPU autodiff).
//!
//! [`net::Network`] is the architecture of `sketchgrasp_model::config` in candle, with parameters
//! named as the runtime's safetensors loader expects; [`trainer::train`] runs the paper's losses
//! (L_gp for the RPN, L_gd for the ROI head) with SGD + momentum, checkpoints, resume and a JSON-lines
//! log; [`trainer::export_model`] writes the `model.toml` + `model.safetensors` pair the runtime
//! loads; [`infer::detect`] decodes grasps the way the runtime does, for evaluation and parity.
//!
//! ```no_run
//! use sketchgrasp_model::config::ModelConfig;
//! use sketchgrasp_train::{net::Network, trainer};
//! let net = Network::new(&ModelConfig::paper(), 0)?;
//! trainer::export_model(&net, std::path::Path::new("out"))?;
//! # Ok::<(), sketchgrasp_train::TrainError>(())
//! ```

pub mod boxes;
pub mod cli;
pub mod data;
pub mod dataset_data;
pub mod distill;
pub mod error;
pub mod eval;
pub mod graph;
pub mod infer;
pub mod net;
pub mod pretrain;
pub mod roi_align;
pub mod targets;
pub mod toy;
pub mod trainer;
pub mod world_data;
pub mod world_eval;

pub use error::TrainError;
