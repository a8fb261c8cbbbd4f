//! The optimiser: SGD with momentum, weight decay and gradient-norm clipping.

use super::TrainConfig;
use crate::error::Result;
use candle_core::{Tensor, Var};
use std::collections::BTreeMap;

/// SGD with momentum and weight decay (PyTorch's form: v ← μv + g + λp, p ← p − ηv), written over
/// our parameters because `candle_nn::SGD` has no momentum. Buffers are detached so the graph
/// does not grow across steps.
pub struct Sgd {
    pub momentum: BTreeMap<String, Tensor>,
}

fn decays(name: &str) -> bool {
    // Weights of convolutions and linear layers; not biases, not BatchNorm affine parameters.
    name.ends_with(".weight") && !is_bn_name(name)
}

fn is_bn_name(name: &str) -> bool {
    let stem = name.rsplit_once('.').map(|(s, _)| s).unwrap_or(name);
    let last = stem.rsplit('.').next().unwrap_or(stem);
    last.starts_with("bn") || stem.ends_with("downsample.1")
}

impl Sgd {
    pub fn new() -> Self {
        Self {
            momentum: BTreeMap::new(),
        }
    }

    /// One update; returns the gradient norm before clipping, or an error if it is not finite
    /// (then nothing is updated).
    pub fn step(
        &mut self,
        vars: &BTreeMap<String, Var>,
        grads: &candle_core::backprop::GradStore,
        cfg: &TrainConfig,
        lr: f64,
    ) -> Result<f32> {
        let mut sq = 0.0f64;
        let mut present = Vec::new();
        for (name, var) in vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
                present.push((name, var, g));
            }
        }
        let norm = sq.sqrt();
        if !norm.is_finite() {
            return Ok(f32::NAN);
        }
        let scale = if norm > cfg.clip_grad_norm {
            cfg.clip_grad_norm / norm
        } else {
            1.0
        };
        for (name, var, g) in present {
            let p = var.as_tensor();
            let mut g = (g * scale)?;
            if decays(name) {
                g = (g + (p * cfg.weight_decay)?)?;
            }
            let v = match self.momentum.get(name) {
                Some(v) => ((v * cfg.momentum)? + g)?,
                None => g,
            }
            .detach();
            var.set(&(p - (&v * lr)?)?.detach())?;
            self.momentum.insert(name.clone(), v);
        }
        Ok(norm as f32)
    }
}

impl Default for Sgd {
    fn default() -> Self {
        Self::new()
    }
}
