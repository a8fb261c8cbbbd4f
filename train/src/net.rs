//! The network of `sketchgrasp_model::config` in candle, with autodiff: ResNet trunk, EdgeConv GCN,
//! fusion, RPN and the light ROI head. Parameters carry the safetensors names the runtime loads.
//!
//! Layout is NCHW (candle's conv layout). BatchNorm runs in train mode (batch statistics, running
//! statistics updated with momentum 0.1 and the unbiased variance, as PyTorch) or eval mode (running
//! statistics): the runtime folds the eval-mode form, so the saved running statistics are what
//! inference sees. candle 0.11 pitfalls shape the code (DESIGN §5): the 3×3/2 max pool is built
//! from pad + narrow + maximum, and every convolution is an im2col gather + GEMM
//! ([`conv2d_gemm`]), which avoids candle's conv2d backward (slow on CPU, and wrong for stride 2
//! when H and W differ in parity).

use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use candle_core::{DType, Device, IndexOp, Tensor, Var, D};
use sketchgrasp_model::config::{
    BatchNormStats, BlockKind, ModelConfig, RoiHeadKind, SketchEncoderKind,
};
use std::cell::RefCell;
use std::collections::BTreeMap;

pub const BN_EPS: f64 = 1e-5;
pub const BN_MOMENTUM: f64 = 0.1;
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Which statistics a BatchNorm call normalises with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum BnStats {
    /// The batch's, updating the running averages (training).
    Train,
    /// Each image's own, leaving the running averages alone (evaluation with
    /// `batch_norm = "image"`).
    Image,
    /// The running averages (evaluation).
    Running,
}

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

    fn stat(&self, name: &str) -> Result<Tensor> {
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
        for (name, var) in &self.vars {
            let t = tensors
                .get(name)
                .ok_or_else(|| bad(name, "missing".into()))?;
            if t.dims() != var.dims() {
                return Err(bad(
                    name,
                    format!("shape {:?}, expected {:?}", t.dims(), var.dims()),
                ));
            }
            var.set(&t.to_dtype(DType::F32)?)?;
        }
        let mut stats = self.stats.borrow_mut();
        for (name, s) in stats.iter_mut() {
            let t = tensors
                .get(name)
                .ok_or_else(|| bad(name, "missing".into()))?;
            if t.dims() != s.dims() {
                return Err(bad(
                    name,
                    format!("shape {:?}, expected {:?}", t.dims(), s.dims()),
                ));
            }
            *s = t.to_dtype(DType::F32)?;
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

struct Builder<'a> {
    init: Init,
    vars: BTreeMap<String, Var>,
    stats: BTreeMap<String, Tensor>,
    dev: &'a Device,
}

impl Builder<'_> {
    fn put(&mut self, name: String, data: Vec<f32>, shape: &[usize]) -> Result<()> {
        let t = Tensor::from_vec(data, shape, self.dev)?;
        self.vars.insert(name, Var::from_tensor(&t)?);
        Ok(())
    }
    fn normal(&mut self, name: String, shape: &[usize], std: f32) -> Result<()> {
        let n = shape.iter().product();
        let data = self.init.normal(n, std);
        self.put(name, data, shape)
    }
    fn constant(&mut self, name: String, shape: &[usize], v: f32) -> Result<()> {
        let n = shape.iter().product();
        self.put(name, vec![v; n], shape)
    }
    /// Kaiming normal, fan-out (torchvision's ResNet init).
    fn conv(&mut self, name: &str, o: usize, i: usize, k: usize) -> Result<()> {
        let std = (2.0 / (o * k * k) as f32).sqrt();
        self.normal(format!("{name}.weight"), &[o, i, k, k], std)
    }
    fn bn(&mut self, name: &str, c: usize, gamma: f32) -> Result<()> {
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
    fn linear(&mut self, name: &str, o: usize, i: usize, std: f32) -> Result<()> {
        self.normal(format!("{name}.weight"), &[o, i], std)?;
        self.constant(format!("{name}.bias"), &[o], 0.0)
    }
}

/// One block of a trunk layer: names and shapes.
#[derive(Clone, Debug)]
struct BlockSpec {
    prefix: String,
    in_ch: usize,
    width: usize,
    out_ch: usize,
    stride: usize,
    /// Dilation of the first 3×3 convolution and of the later ones (a stride-8 `layer3`).
    first_dilation: usize,
    later_dilation: usize,
    downsample: bool,
}

fn trunk_blocks(config: &ModelConfig) -> Vec<BlockSpec> {
    let t = &config.trunk;
    let expansion = match t.block {
        BlockKind::Basic => 1,
        BlockKind::Bottleneck => 4,
    };
    let mut in_ch = t.base_width;
    let mut out = Vec::new();
    for (li, &n) in t.layers.iter().enumerate() {
        let planes = t.base_width << li;
        for b in 0..n {
            let g = t.block_geometry(li, b);
            let stride = g.stride;
            let out_ch = planes * expansion;
            out.push(BlockSpec {
                prefix: format!("layer{}.{b}", li + 1),
                in_ch,
                width: planes,
                out_ch,
                stride,
                first_dilation: g.first_dilation,
                later_dilation: g.later_dilation,
                downsample: b == 0 && (stride != 1 || in_ch != out_ch),
            });
            in_ch = out_ch;
        }
    }
    out
}

/// Outputs of the RPN for one query: logits `[A·h·w]`, deltas `[A·h·w, 4]` (anchor-major order).
pub struct RpnOut {
    pub logits: Tensor,
    pub deltas: Tensor,
}

pub struct Network {
    pub config: ModelConfig,
    pub params: Params,
    blocks: Vec<BlockSpec>,
    pub device: Device,
}

impl Network {
    /// A network with seeded random weights (the training starting point, and the parity test's).
    pub fn new(config: &ModelConfig, seed: u64) -> Result<Self> {
        config
            .validate()
            .map_err(|e| TrainError::Unsupported(e.to_string()))?;
        if config.sketch.kind != SketchEncoderKind::Graph {
            return Err(TrainError::Unsupported(
                "training supports the graph sketch encoder only".into(),
            ));
        }
        if config.roi_head.kind != RoiHeadKind::Light {
            return Err(TrainError::Unsupported(
                "training supports the light ROI head only".into(),
            ));
        }
        let dev = Device::Cpu;
        let mut b = Builder {
            init: Init::new(seed),
            vars: BTreeMap::new(),
            stats: BTreeMap::new(),
            dev: &dev,
        };
        let bw = config.trunk.base_width;
        b.conv("conv1", bw, 3, 7)?;
        b.bn("bn1", bw, 1.0)?;
        let blocks = trunk_blocks(config);
        for blk in &blocks {
            let p = &blk.prefix;
            match config.trunk.block {
                BlockKind::Basic => {
                    b.conv(&format!("{p}.conv1"), blk.width, blk.in_ch, 3)?;
                    b.bn(&format!("{p}.bn1"), blk.width, 1.0)?;
                    b.conv(&format!("{p}.conv2"), blk.out_ch, blk.width, 3)?;
                    // Zero-init the last BN of each residual branch: blocks start as identities,
                    // which is what makes training from scratch stable.
                    b.bn(&format!("{p}.bn2"), blk.out_ch, 0.0)?;
                }
                BlockKind::Bottleneck => {
                    b.conv(&format!("{p}.conv1"), blk.width, blk.in_ch, 1)?;
                    b.bn(&format!("{p}.bn1"), blk.width, 1.0)?;
                    b.conv(&format!("{p}.conv2"), blk.width, blk.width, 3)?;
                    b.bn(&format!("{p}.bn2"), blk.width, 1.0)?;
                    b.conv(&format!("{p}.conv3"), blk.out_ch, blk.width, 1)?;
                    b.bn(&format!("{p}.bn3"), blk.out_ch, 0.0)?;
                }
            }
            if blk.downsample {
                b.conv(&format!("{p}.downsample.0"), blk.out_ch, blk.in_ch, 1)?;
                b.bn(&format!("{p}.downsample.1"), blk.out_ch, 1.0)?;
            }
        }
        let c = config.feature_channels();
        let h = config.sketch.hidden;
        b.linear("sketch.conv0.lin", h, 4, (2.0 / 4.0f32).sqrt())?;
        for l in 1..=3 {
            // Residual branches start small so the stacked GCN begins near the identity.
            b.linear(
                &format!("sketch.conv{l}.lin"),
                h,
                2 * h,
                (1.0 / (2 * h) as f32).sqrt(),
            )?;
        }
        b.linear("sketch.proj", c, 4 * h, (2.0 / (4 * h) as f32).sqrt())?;
        b.bn("sketch.bn", c, 1.0)?;
        b.normal(
            "fusion.weight".into(),
            &[c, 2 * c, 1, 1],
            (1.0 / c as f32).sqrt(),
        )?;
        let m = config.rpn.mid_channels;
        let a = config.rpn.num_anchors();
        b.normal("rpn.conv.weight".into(), &[m, c, 3, 3], 0.01)?;
        b.constant("rpn.conv.bias".into(), &[m], 0.0)?;
        b.normal("rpn.cls_logits.weight".into(), &[a, m, 1, 1], 0.01)?;
        b.constant("rpn.cls_logits.bias".into(), &[a], 0.0)?;
        b.normal("rpn.bbox_pred.weight".into(), &[4 * a, m, 1, 1], 0.01)?;
        b.constant("rpn.bbox_pred.bias".into(), &[4 * a], 0.0)?;
        let rh = &config.roi_head;
        let (r, f, p, k) = (
            rh.reduce_channels,
            rh.fc_width,
            rh.pool_size,
            rh.num_classes,
        );
        b.conv("roi_head.reduce", r, c, 1)?;
        b.constant("roi_head.reduce.bias".into(), &[r], 0.0)?;
        b.linear(
            "roi_head.fc6",
            f,
            r * p * p,
            (2.0 / (r * p * p) as f32).sqrt(),
        )?;
        b.linear("roi_head.fc7", f, f, (2.0 / f as f32).sqrt())?;
        b.linear("roi_head.cls_score", k, f, 0.01)?;
        b.linear("roi_head.bbox_pred", 4 * k, f, 0.001)?;
        let params = Params {
            vars: b.vars,
            stats: RefCell::new(b.stats),
        };
        Ok(Self {
            config: config.clone(),
            params,
            blocks,
            device: dev,
        })
    }

    fn w(&self, name: &str) -> Result<&Tensor> {
        self.params.var(name)
    }

    /// BatchNorm over all dimensions but 1 (channels) of a rank-2 or rank-4 tensor.
    fn bn(&self, x: &Tensor, name: &str, train: bool) -> Result<Tensor> {
        self.bn_with(
            x,
            name,
            if train {
                BnStats::Train
            } else {
                BnStats::Running
            },
        )
    }

    /// The trunk's BatchNorm: in evaluation, the statistics `trunk.batch_norm` names.
    fn trunk_bn(&self, x: &Tensor, name: &str, train: bool) -> Result<Tensor> {
        let stats = match (train, self.config.trunk.batch_norm) {
            (true, _) => BnStats::Train,
            (false, BatchNormStats::Running) => BnStats::Running,
            (false, BatchNormStats::Image) => BnStats::Image,
        };
        self.bn_with(x, name, stats)
    }

    fn bn_with(&self, x: &Tensor, name: &str, stats: BnStats) -> Result<Tensor> {
        if stats == BnStats::Image {
            // Each image with its own statistics over its pixels (the runtime's `image` mode).
            let c = x.dims4()?.1;
            let gamma = self.w(&format!("{name}.weight"))?.reshape((1, c, 1, 1))?;
            let beta = self.w(&format!("{name}.bias"))?.reshape((1, c, 1, 1))?;
            let mean = x.mean_keepdim(3)?.mean_keepdim(2)?;
            let d = x.broadcast_sub(&mean)?;
            let var = d.sqr()?.mean_keepdim(3)?.mean_keepdim(2)?;
            let inv = (var + BN_EPS)?.sqrt()?.recip()?;
            return Ok(d
                .broadcast_mul(&inv)?
                .broadcast_mul(&gamma)?
                .broadcast_add(&beta)?);
        }
        let c = x.dim(1)?;
        let shape: Vec<usize> = if x.rank() == 4 {
            vec![1, c, 1, 1]
        } else {
            vec![1, c]
        };
        let gamma = self
            .w(&format!("{name}.weight"))?
            .reshape(shape.as_slice())?;
        let beta = self.w(&format!("{name}.bias"))?.reshape(shape.as_slice())?;
        let (mean, var) = if stats == BnStats::Train {
            let n = x.elem_count() / c;
            let xt = x.transpose(0, 1)?.contiguous()?.reshape((c, n))?;
            let mean = xt.mean_keepdim(1)?;
            let var = xt.broadcast_sub(&mean)?.sqr()?.mean_keepdim(1)?;
            let mut stats = self.params.stats.borrow_mut();
            let unbiased = n as f64 / (n.max(2) - 1) as f64;
            for (key, val, scale) in [
                ("running_mean", &mean, 1.0),
                ("running_var", &var, unbiased),
            ] {
                let full = format!("{name}.{key}");
                let old = stats.get(&full).cloned().ok_or_else(|| {
                    TrainError::Unsupported(format!("missing statistic `{full}`"))
                })?;
                let new = ((old * (1.0 - BN_MOMENTUM))?
                    + (val.detach().flatten_all()? * (BN_MOMENTUM * scale))?)?;
                stats.insert(full, new);
            }
            (
                mean.reshape(shape.as_slice())?,
                var.reshape(shape.as_slice())?,
            )
        } else {
            (
                self.params
                    .stat(&format!("{name}.running_mean"))?
                    .reshape(shape.as_slice())?,
                self.params
                    .stat(&format!("{name}.running_var"))?
                    .reshape(shape.as_slice())?,
            )
        };
        let inv = (var + BN_EPS)?.sqrt()?.recip()?;
        Ok(x.broadcast_sub(&mean)?
            .broadcast_mul(&(inv.broadcast_mul(&gamma))?)?
            .broadcast_add(&beta)?)
    }

    fn conv(&self, x: &Tensor, name: &str, stride: usize, pad: usize) -> Result<Tensor> {
        conv2d_gemm(x, self.w(&format!("{name}.weight"))?, stride, pad)
    }

    /// A 3×3 convolution with padding equal to its dilation (size-preserving at stride 1).
    fn conv3x3(&self, x: &Tensor, name: &str, stride: usize, dilation: usize) -> Result<Tensor> {
        conv2d_gemm_dilated(
            x,
            self.w(&format!("{name}.weight"))?,
            stride,
            dilation,
            dilation,
        )
    }

    fn conv_bias(&self, x: &Tensor, name: &str, pad: usize) -> Result<Tensor> {
        let b = self.w(&format!("{name}.bias"))?;
        let y = conv2d_gemm(x, self.w(&format!("{name}.weight"))?, 1, pad)?;
        Ok(y.broadcast_add(&b.reshape((1, b.dim(0)?, 1, 1))?)?)
    }

    fn linear(&self, x: &Tensor, name: &str) -> Result<Tensor> {
        let w = self.w(&format!("{name}.weight"))?;
        let b = self.w(&format!("{name}.bias"))?;
        Ok(x.matmul(&w.t()?)?.broadcast_add(b)?)
    }

    /// ImageNet normalisation of an RGB `[0,1]` image given as HWC floats → `[1, 3, H, W]`.
    pub fn image_tensor(&self, rgb_hwc: &[f32], height: usize, width: usize) -> Result<Tensor> {
        if rgb_hwc.len() != height * width * 3 {
            return Err(TrainError::BadSample(format!(
                "image has {} floats, expected {height}×{width}×3",
                rgb_hwc.len()
            )));
        }
        let mut chw = vec![0.0f32; rgb_hwc.len()];
        let hw = height * width;
        for (i, px) in rgb_hwc.chunks_exact(3).enumerate() {
            for c in 0..3 {
                chw[c * hw + i] = (px[c] - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            }
        }
        Ok(Tensor::from_vec(chw, (1, 3, height, width), &self.device)?)
    }

    /// The trunk: normalised image `[1, 3, H, W]` → Fc `[1, C, H/s, W/s]` (s the output stride).
    pub fn trunk(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (h, w) = (x.dim(2)?, x.dim(3)?);
        if h % 16 != 0 || w % 16 != 0 {
            return Err(TrainError::BadSample(format!(
                "input {w}×{h} is not a multiple of 16"
            )));
        }
        let x = self.conv(x, "conv1", 2, 3)?;
        let x = self.trunk_bn(&x, "bn1", train)?.relu()?;
        let mut x = max_pool_3x3_s2(&x)?;
        for blk in &self.blocks {
            let p = &blk.prefix;
            let identity = if blk.downsample {
                let d = self.conv(&x, &format!("{p}.downsample.0"), blk.stride, 0)?;
                self.trunk_bn(&d, &format!("{p}.downsample.1"), train)?
            } else {
                x.clone()
            };
            let y = match self.config.trunk.block {
                BlockKind::Basic => {
                    let y =
                        self.conv3x3(&x, &format!("{p}.conv1"), blk.stride, blk.first_dilation)?;
                    let y = self.trunk_bn(&y, &format!("{p}.bn1"), train)?.relu()?;
                    let y = self.conv3x3(&y, &format!("{p}.conv2"), 1, blk.later_dilation)?;
                    self.trunk_bn(&y, &format!("{p}.bn2"), train)?
                }
                BlockKind::Bottleneck => {
                    let y = self.conv(&x, &format!("{p}.conv1"), 1, 0)?;
                    let y = self.trunk_bn(&y, &format!("{p}.bn1"), train)?.relu()?;
                    let y =
                        self.conv3x3(&y, &format!("{p}.conv2"), blk.stride, blk.first_dilation)?;
                    let y = self.trunk_bn(&y, &format!("{p}.bn2"), train)?.relu()?;
                    let y = self.conv(&y, &format!("{p}.conv3"), 1, 0)?;
                    self.trunk_bn(&y, &format!("{p}.bn3"), train)?
                }
            };
            x = (y + identity)?.relu()?;
        }
        Ok(x)
    }

    /// The GCN over a batch of sketch graphs → Fs `[B, C]`. BatchNorm statistics (train mode) are
    /// taken over the nodes of all graphs in the batch.
    pub fn sketch(&self, graphs: &[&SketchGraph], train: bool) -> Result<Tensor> {
        let mut xs = Vec::new();
        let mut idx_i = Vec::new();
        let mut idx_j = Vec::new();
        let mut mask = Vec::new();
        let mut offsets = Vec::new();
        let degree = graphs
            .iter()
            .flat_map(|g| g.neighbours.iter().map(|n| n.len() + 1))
            .max()
            .unwrap_or(1);
        let mut base = 0u32;
        for g in graphs {
            g.validate()?;
            offsets.push((base as usize, g.nodes.len()));
            for (i, p) in g.nodes.iter().enumerate() {
                xs.extend_from_slice(p);
                // N(i) = neighbours ∪ {i}, each once: candle's max sends the gradient to every
                // tied entry, so a repeated neighbour would count twice. Padding slots are masked
                // to 0, which never beats a real entry (ReLU outputs are ≥ 0).
                let mut list: Vec<u32> = vec![i as u32];
                for &j in &g.neighbours[i] {
                    if !list.contains(&(j as u32)) {
                        list.push(j as u32);
                    }
                }
                for slot in 0..degree {
                    idx_i.push(base + i as u32);
                    idx_j.push(base + list.get(slot).copied().unwrap_or(i as u32));
                    mask.push(if slot < list.len() { 1.0f32 } else { 0.0 });
                }
            }
            base += g.nodes.len() as u32;
        }
        let n = base as usize;
        let dev = &self.device;
        let x = Tensor::from_vec(xs, (n, 2), dev)?;
        let ii = Tensor::from_vec(idx_i, n * degree, dev)?;
        let jj = Tensor::from_vec(idx_j, n * degree, dev)?;
        let mask = Tensor::from_vec(mask, (n * degree, 1), dev)?;
        let edge_conv = |x: &Tensor, name: &str| -> Result<Tensor> {
            let xi = x.index_select(&ii, 0)?;
            let xj = x.index_select(&jj, 0)?;
            let e = Tensor::cat(&[&xi, &(xj - &xi)?], 1)?;
            let y = self.linear(&e, name)?.relu()?.broadcast_mul(&mask)?;
            let hdim = y.dim(1)?;
            Ok(y.reshape((n, degree, hdim))?.max(1)?)
        };
        let x0 = edge_conv(&x, "sketch.conv0.lin")?;
        let x1 = (&x0 + edge_conv(&x0, "sketch.conv1.lin")?)?;
        let x2 = (&x1 + edge_conv(&x1, "sketch.conv2.lin")?)?;
        let x3 = (&x2 + edge_conv(&x2, "sketch.conv3.lin")?)?;
        let cat = Tensor::cat(&[&x0, &x1, &x2, &x3], 1)?;
        let y = self.linear(&cat, "sketch.proj")?;
        let y = self.bn(&y, "sketch.bn", train)?.relu()?;
        let pooled: Vec<Tensor> = offsets
            .iter()
            .map(|&(o, len)| y.narrow(0, o, len)?.max_keepdim(0))
            .collect::<candle_core::Result<_>>()?;
        Ok(Tensor::cat(&pooled, 0)?)
    }

    /// The fused map F = W·[Fc ⊙ Fs ; Fc] for one sketch feature `fs` `[C]`: `[1, C, h, w]`.
    pub fn fuse(&self, fc: &Tensor, fs: &Tensor) -> Result<Tensor> {
        let (_, c, h, w) = fc.dims4()?;
        let wt = self.w("fusion.weight")?.reshape((c, 2 * c))?;
        // W·[Fc⊙Fs; Fc] = (W₁·diag(Fs) + W₂)·Fc: one C×C matrix per query.
        let w1 = wt.narrow(1, 0, c)?.broadcast_mul(&fs.reshape((1, c))?)?;
        let w2 = wt.narrow(1, c, c)?;
        let weff = (w1 + w2)?;
        let f = weff.matmul(&fc.reshape((c, h * w))?)?;
        Ok(f.reshape((1, c, h, w))?)
    }

    pub fn rpn(&self, f: &Tensor) -> Result<RpnOut> {
        let (_, _, h, w) = f.dims4()?;
        let a = self.config.rpn.num_anchors();
        let t = self.conv_bias(f, "rpn.conv", 1)?.relu()?;
        let logits = self
            .conv_bias(&t, "rpn.cls_logits", 0)?
            .reshape(a * h * w)?;
        let deltas = self
            .conv_bias(&t, "rpn.bbox_pred", 0)?
            .reshape((a, 4, h * w))?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((a * h * w, 4))?;
        Ok(RpnOut { logits, deltas })
    }

    /// The ROI head's reduction without its bias, laid out for pooling: `[h·w, R]`. The head is
    /// `ReLU(reduce(ROIAlign(F)))` per ROI; the reduction is linear, so it runs once on the map
    /// before ROI Align and the bias and ReLU after it (exactly what the runtime does).
    pub fn roi_features(&self, f: &Tensor) -> Result<Tensor> {
        let (_, _, h, w) = f.dims4()?;
        let r = self.config.roi_head.reduce_channels;
        let red = conv2d_gemm(f, self.w("roi_head.reduce.weight")?, 1, 0)?;
        Ok(red.reshape((r, h * w))?.t()?.contiguous()?)
    }

    /// ROI head on `rois` (input pixels): class logits `[n, K]` and deltas `[n, 4K]`.
    pub fn roi_head(
        &self,
        feats: &Tensor,
        fh: usize,
        fw: usize,
        rois: &[crate::boxes::BoxF],
    ) -> Result<(Tensor, Tensor)> {
        let rh = &self.config.roi_head;
        let (p, r) = (rh.pool_size, rh.reduce_channels);
        let n = rois.len();
        let taps = std::sync::Arc::new(crate::roi_align::RoiTaps::new(
            rois,
            fh,
            fw,
            1.0 / self.config.trunk.stride() as f32,
            p,
            rh.sampling_ratio,
        ));
        let pooled = taps
            .pool(feats)?
            .broadcast_add(self.w("roi_head.reduce.bias")?)?
            .relu()?
            .reshape((n, p * p, r))?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((n, r * p * p))?;
        let x = self.linear(&pooled, "roi_head.fc6")?.relu()?;
        let x = self.linear(&x, "roi_head.fc7")?.relu()?;
        Ok((
            self.linear(&x, "roi_head.cls_score")?,
            self.linear(&x, "roi_head.bbox_pred")?,
        ))
    }
}

/// Convolution of a batch-1 NCHW map as im2col + one GEMM, built from ops (pad, narrow, reshape,
/// cat, matmul) whose gradients are exact in candle. candle 0.11's own conv2d backward is both
/// slow on CPU (its input gradient is a direct transposed convolution: ≈ 10× this) and wrong for
/// stride 2 when H and W differ in parity; this form has neither problem. Stride 1 or 2.
pub fn conv2d_gemm(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    conv2d_gemm_dilated(x, w, stride, pad, 1)
}

/// [`conv2d_gemm`] with the kernel's taps `dilation` pixels apart.
pub fn conv2d_gemm_dilated(
    x: &Tensor,
    w: &Tensor,
    stride: usize,
    pad: usize,
    dilation: usize,
) -> Result<Tensor> {
    let (n, c, h, wd) = x.dims4()?;
    let (o, ci, kh, kw) = w.dims4()?;
    if n != 1 || ci != c || !(stride == 1 || stride == 2) || dilation == 0 {
        return Err(TrainError::Unsupported(format!(
            "conv of a {:?} map by a {:?} kernel at stride {stride}",
            x.dims(),
            w.dims()
        )));
    }
    let (span_h, span_w) = (dilation * (kh - 1) + 1, dilation * (kw - 1) + 1);
    if h + 2 * pad < span_h || wd + 2 * pad < span_w {
        return Err(TrainError::Unsupported(format!(
            "conv of a {:?} map by a {:?} kernel (dilation {dilation}): the map is too small",
            x.dims(),
            w.dims()
        )));
    }
    let ho = (h + 2 * pad - span_h) / stride + 1;
    let wo = (wd + 2 * pad - span_w) / stride + 1;
    let xp = if pad > 0 {
        x.pad_with_zeros(2, pad, pad)?.pad_with_zeros(3, pad, pad)?
    } else {
        x.clone()
    };
    let (hp, wp) = (h + 2 * pad, wd + 2 * pad);
    // One gather of every window tap: index (ky·kw + kx)·ho·wo + oy·wo + ox into the padded map.
    // Its backward is a single index-add (candle's narrow backward is a slow zero-pad + cat).
    let mut idx = Vec::with_capacity(kh * kw * ho * wo);
    for ky in 0..kh {
        for kx in 0..kw {
            for oy in 0..ho {
                for ox in 0..wo {
                    idx.push(
                        ((oy * stride + ky * dilation) * wp + ox * stride + kx * dilation) as u32,
                    );
                }
            }
        }
    }
    let idx = Tensor::from_vec(idx, kh * kw * ho * wo, x.device())?;
    let cols = xp
        .reshape((c, hp * wp))?
        .index_select(&idx, 1)?
        .reshape((c, kh * kw, ho * wo))?
        .transpose(0, 1)?
        .contiguous()?
        .reshape((kh * kw * c, ho * wo))?;
    // Kernel [O, C, kh, kw] → [O, kh·kw·C], matching the (ky, kx, c) order of `cols`.
    let wm = w
        .permute((0, 2, 3, 1))?
        .contiguous()?
        .reshape((o, kh * kw * c))?;
    Ok(wm.matmul(&cols)?.reshape((1, o, ho, wo))?)
}

/// The padded 3×3/2 max pool of torchvision's stem (padding 1), on a post-ReLU map (values ≥ 0, so
/// zero padding is exact) with even H and W, built from ops whose gradients candle 0.11 gets right.
pub fn max_pool_3x3_s2(x: &Tensor) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    if h % 2 != 0 || w % 2 != 0 {
        return Err(TrainError::Unsupported(format!(
            "stem max pool needs even map sides, got {h}×{w}"
        )));
    }
    let xp = x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?;
    let mut out: Option<Tensor> = None;
    for dy in 0..3 {
        for dx in 0..3 {
            // Window offset (dy, dx) of every output: padded rows dy, dy+2, ..., taken by
            // reshaping into pairs and keeping the first of each pair.
            let v = xp
                .narrow(2, dy, h)?
                .narrow(3, dx, w)?
                .contiguous()?
                .reshape((n, c, h / 2, 2, w / 2, 2))?
                .i((.., .., .., 0, .., 0))?
                .contiguous()?;
            out = Some(match out {
                None => v,
                Some(o) => o.maximum(&v)?,
            });
        }
    }
    out.ok_or_else(|| TrainError::Unsupported("empty pool".into()))
}

/// Sum of the last dimension's softmax, composite so that it has a gradient (candle's fused
/// `softmax_last_dim` has none).
pub fn softmax_last(x: &Tensor) -> Result<Tensor> {
    let m = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&m)?.exp()?;
    Ok(e.broadcast_div(&e.sum_keepdim(D::Minus1)?)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_conv_matches_candle_conv() {
        let dev = Device::Cpu;
        // Odd sizes and mixed parity on purpose: candle's forward is the reference here.
        for (h, w, k, stride, pad, dil) in [
            (7, 10, 3, 1, 1, 1),
            (9, 6, 3, 2, 1, 1),
            (12, 17, 7, 2, 3, 1),
            (5, 8, 1, 2, 0, 1),
            (6, 6, 1, 1, 0, 1),
            (8, 11, 3, 1, 2, 2),
            (9, 7, 3, 2, 2, 2),
        ] {
            let x = Tensor::randn(0f32, 1.0, (1, 3, h, w), &dev).unwrap();
            let k = Tensor::randn(0f32, 1.0, (4, 3, k, k), &dev).unwrap();
            let a = x.conv2d(&k, pad, stride, dil, 1).unwrap();
            let b = conv2d_gemm_dilated(&x, &k, stride, pad, dil).unwrap();
            assert_eq!(a.dims(), b.dims());
            let d = (a - b)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(d < 1e-4, "{h}x{w} k{k:?} s{stride} d{dil}: {d}");
        }
    }

    #[test]
    fn max_pool_matches_a_naive_pool() {
        let dev = Device::Cpu;
        let (h, w) = (6, 8);
        let data: Vec<f32> = (0..2 * h * w)
            .map(|i| ((i * 37 % 23) as f32 * 0.1).max(0.0))
            .collect();
        let x = Tensor::from_vec(data.clone(), (1, 2, h, w), &dev).unwrap();
        let y = max_pool_3x3_s2(&x).unwrap();
        let got: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        let mut k = 0;
        for c in 0..2 {
            for oy in 0..h / 2 {
                for ox in 0..w / 2 {
                    let mut m = f32::MIN;
                    for dy in 0..3 {
                        for dx in 0..3 {
                            let (iy, ix) = ((2 * oy + dy) as i64 - 1, (2 * ox + dx) as i64 - 1);
                            if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                m = m.max(data[(c * h + iy as usize) * w + ix as usize]);
                            }
                        }
                    }
                    assert_eq!(got[k], m);
                    k += 1;
                }
            }
        }
    }

    #[test]
    fn max_pool_gradient_reaches_each_window_maximum() {
        let dev = Device::Cpu;
        // Distinct values: each output's gradient lands on exactly one input.
        let data: Vec<f32> = (0..16).map(|i| ((i * 7) % 16) as f32).collect();
        let v = Var::from_tensor(&Tensor::from_vec(data, (1, 1, 4, 4), &dev).unwrap()).unwrap();
        let y = max_pool_3x3_s2(v.as_tensor()).unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        let gx: Vec<f32> = g.get(&v).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(gx.iter().sum::<f32>(), 4.0);
    }
}
