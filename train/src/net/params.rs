//! Trainable parameters by safetensors name, their deterministic initialisation, and the builder
//! that creates them with the runtime's shapes.

use crate::error::{Result, TrainError};
use candle_core::{DType, Device, Tensor, Var};
use std::cell::RefCell;
use std::collections::BTreeMap;

/// Trainable parameters and BatchNorm running statistics, by safetensors name.
pub struct Params {
    pub vars: BTreeMap<String, Var>,
    pub stats: RefCell<BTreeMap<String, Tensor>>,
}

impl Params {
    pub fn var(&self, name: &str) -> Result<&Tensor> {
        self.vars
            .get(name)
            .map(|v| v.as_tensor())
            .ok_or_else(|| TrainError::Unsupported(format!("missing parameter `{name}`")))
    }

    pub(super) fn stat(&self, name: &str) -> Result<Tensor> {
        self.stats
            .borrow()
            .get(name)
            .cloned()
            .ok_or_else(|| TrainError::Unsupported(format!("missing statistic `{name}`")))
    }

    /// Every tensor the runtime loads, by name (parameters and running statistics).
    pub fn export(&self) -> BTreeMap<String, Tensor> {
        let mut out: BTreeMap<String, Tensor> = self
            .vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
            .collect();
        for (k, v) in self.stats.borrow().iter() {
            out.insert(k.clone(), v.clone());
        }
        out
    }

    /// Overwrite parameters and statistics from `tensors`; every expected name must be present with
    /// the expected shape.
    pub fn import(&self, tensors: &BTreeMap<String, Tensor>, origin: &str) -> Result<()> {
        let bad = |name: &str, why: String| TrainError::Weights {
            path: origin.to_string(),
            name: name.to_string(),
            why,
        };
        // The tensor named `name`, of shape `dims`.
        let get = |name: &str, dims: &[usize]| -> Result<&Tensor> {
            let t = tensors
                .get(name)
                .ok_or_else(|| bad(name, "missing".into()))?;
            if t.dims() != dims {
                return Err(bad(
                    name,
                    format!("shape {:?}, expected {:?}", t.dims(), dims),
                ));
            }
            Ok(t)
        };
        for (name, var) in &self.vars {
            var.set(&get(name, var.dims())?.to_dtype(DType::F32)?)?;
        }
        let mut stats = self.stats.borrow_mut();
        for (name, s) in stats.iter_mut() {
            *s = get(name, s.dims())?.to_dtype(DType::F32)?;
        }
        Ok(())
    }
}

/// Deterministic parameter initialisation (a tiny xorshift + Box-Muller, so seeds are stable
/// across candle versions).
pub(crate) struct Init {
    state: u64,
}

impl Init {
    pub(crate) fn new(seed: u64) -> Self {
        Self {
            state: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1,
        }
    }
    fn uniform(&mut self) -> f32 {
        self.state ^= self.state << 13;
        self.state ^= self.state >> 7;
        self.state ^= self.state << 17;
        ((self.state >> 40) as f32 + 0.5) / (1u64 << 24) as f32
    }
    pub(crate) fn normal(&mut self, n: usize, std: f32) -> Vec<f32> {
        (0..n)
            .map(|_| {
                let (u1, u2) = (self.uniform(), self.uniform());
                std * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
            })
            .collect()
    }
}

/// Creates every parameter with its runtime name and shape, in a fixed order (so a seed gives
/// the same weights every time).
pub(super) struct Builder<'a> {
    init: Init,
    vars: BTreeMap<String, Var>,
    stats: BTreeMap<String, Tensor>,
    dev: &'a Device,
}

impl<'a> Builder<'a> {
    pub(super) fn new(seed: u64, dev: &'a Device) -> Self {
        Self {
            init: Init::new(seed),
            vars: BTreeMap::new(),
            stats: BTreeMap::new(),
            dev,
        }
    }
    pub(super) fn finish(self) -> Params {
        Params {
            vars: self.vars,
            stats: RefCell::new(self.stats),
        }
    }
    fn put(&mut self, name: String, data: Vec<f32>, shape: &[usize]) -> Result<()> {
        let t = Tensor::from_vec(data, shape, self.dev)?;
        self.vars.insert(name, Var::from_tensor(&t)?);
        Ok(())
    }
    pub(super) fn normal(&mut self, name: String, shape: &[usize], std: f32) -> Result<()> {
        let n = shape.iter().product();
        let data = self.init.normal(n, std);
        self.put(name, data, shape)
    }
    pub(super) fn constant(&mut self, name: String, shape: &[usize], v: f32) -> Result<()> {
        let n = shape.iter().product();
        self.put(name, vec![v; n], shape)
    }
    /// Kaiming normal, fan-out (torchvision's ResNet init).
    pub(super) fn conv(&mut self, name: &str, o: usize, i: usize, k: usize) -> Result<()> {
        let std = (2.0 / (o * k * k) as f32).sqrt();
        self.normal(format!("{name}.weight"), &[o, i, k, k], std)
    }
    pub(super) fn bn(&mut self, name: &str, c: usize, gamma: f32) -> Result<()> {
        self.constant(format!("{name}.weight"), &[c], gamma)?;
        self.constant(format!("{name}.bias"), &[c], 0.0)?;
        self.stats.insert(
            format!("{name}.running_mean"),
            Tensor::zeros(c, DType::F32, self.dev)?,
        );
        self.stats.insert(
            format!("{name}.running_var"),
            Tensor::ones(c, DType::F32, self.dev)?,
        );
        Ok(())
    }
    pub(super) fn linear(&mut self, name: &str, o: usize, i: usize, std: f32) -> Result<()> {
        self.normal(format!("{name}.weight"), &[o, i], std)?;
        self.constant(format!("{name}.bias"), &[o], 0.0)
    }
}
