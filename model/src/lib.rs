//! The sketch-conditioned grasp network of "I Know What You Draw" (Lin et al., ICRA 2022), on faer.
//!
//! Tensors are NHWC f32 over borrowed memory; every op has a naive reference beside its fast path.
//! [`config`] is the architecture contract shared with training (`sketchgrasp-train`): the same config
//! file and the same safetensors names load here and there.

pub mod config;
pub mod grasp;
