//! The network of `sketchgrasp_model::config` in candle, with autodiff: ResNet trunk, sketch
//! encoder (EdgeConv GCN, or the image variant: rasterised sketch through its own ResNet trunk),
//! fusion, RPN and the light ROI head. Parameters carry the safetensors names the runtime loads.
//!
//! Layout is NCHW (candle's conv layout). BatchNorm runs in train mode (batch statistics, running
//! statistics updated with momentum 0.1 and the unbiased variance, as PyTorch) or eval mode (running
//! statistics): the runtime folds the eval-mode form, so the saved running statistics are what
//! inference sees. candle 0.11 pitfalls shape the code (DESIGN §5): the 3×3/2 max pool is built
//! from pad + narrow + maximum, and every convolution is an im2col gather + GEMM
//! ([`conv2d_gemm`]), which avoids candle's conv2d backward (slow on CPU, and wrong for stride 2
//! when H and W differ in parity).
//!
//! Modules: [`params`] (names, init), [`trunk`] (any ResNet trunk under a name prefix),
//! [`sketch`] (the two sketch encoders), [`ops`] (convolution, pooling, softmax); the heads here.

mod ops;
mod params;
mod sketch;
mod trunk;

pub use ops::{conv2d_gemm, conv2d_gemm_dilated, max_pool_3x3_s2, softmax_last};
pub(crate) use params::Init;
pub use params::Params;
pub use sketchgrasp_model::{IMAGENET_MEAN, IMAGENET_STD};

use crate::error::{Result, TrainError};
use candle_core::{Device, Tensor};
use params::Builder;
use sketch::SketchNet;
use sketchgrasp_model::config::{ModelConfig, RoiHeadKind};
use trunk::TrunkNet;

pub const BN_EPS: f64 = 1e-5;
pub const BN_MOMENTUM: f64 = 0.1;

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

/// Outputs of the RPN for one query: logits `[A·h·w]`, deltas `[A·h·w, 4]` (anchor-major order).
pub struct RpnOut {
    pub logits: Tensor,
    pub deltas: Tensor,
}

pub struct Network {
    pub config: ModelConfig,
    pub params: Params,
    /// The image trunk (Fc).
    main_trunk: TrunkNet,
    sketch_net: SketchNet,
    pub device: Device,
}

impl Network {
    /// A network with seeded random weights (the training starting point, and the parity test's).
    pub fn new(config: &ModelConfig, seed: u64) -> Result<Self> {
        config
            .validate()
            .map_err(|e| TrainError::Unsupported(e.to_string()))?;
        if config.roi_head.kind != RoiHeadKind::Light {
            return Err(TrainError::Unsupported(
                "training supports the light ROI head only".into(),
            ));
        }
        let dev = Device::Cpu;
        let mut b = Builder::new(seed, &dev);
        let main_trunk = TrunkNet::build(&mut b, "", &config.trunk)?;
        let sketch_net = SketchNet::build(&mut b, config)?;
        let c = config.feature_channels();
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
        Ok(Self {
            config: config.clone(),
            params: b.finish(),
            main_trunk,
            sketch_net,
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
    /// The trunk: normalised image `[1, 3, H, W]` → Fc `[1, C, H/s, W/s]` (s the output stride).
    pub fn trunk(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.run_trunk(&self.main_trunk, x, train)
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
        let align = crate::boxes::RoiAlign {
            fh,
            fw,
            spatial_scale: 1.0 / self.config.trunk.stride() as f32,
            pool: p,
            sampling: rh.sampling_ratio,
        };
        let taps = std::sync::Arc::new(crate::roi_align::RoiTaps::new(rois, align));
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
