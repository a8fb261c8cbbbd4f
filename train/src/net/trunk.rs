//! The torchvision-style ResNet trunk cut after `layer3` (the layout of `model/src/trunk.rs`),
//! parameters and forward, for any `(prefix, TrunkConfig)`: the main trunk (no prefix, `trunk`)
//! and the image sketch encoder's (`sketch_cnn.`, `sketch.raster_trunk`) are the same code.

use super::ops::{conv2d_gemm, conv2d_gemm_dilated, max_pool_3x3_s2};
use super::params::Builder;
use super::{BnStats, Network};
use crate::error::{Result, TrainError};
use candle_core::Tensor;
use sketchgrasp_model::config::{BatchNormStats, BlockKind, TrunkConfig};

/// One block of a trunk layer: names and shapes.
#[derive(Clone, Debug)]
struct BlockSpec {
    /// Full name prefix, e.g. `sketch_cnn.layer2.0`.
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

/// A trunk's configuration, tensor-name prefix and block layout.
#[derive(Clone, Debug)]
pub(super) struct TrunkNet {
    prefix: String,
    config: TrunkConfig,
    blocks: Vec<BlockSpec>,
}

impl TrunkNet {
    /// Lays out the trunk and creates its parameters (He init; each residual branch's last BN
    /// zero-initialised) under `prefix`.
    pub(super) fn build(b: &mut Builder, prefix: &str, config: &TrunkConfig) -> Result<Self> {
        let t = Self {
            prefix: prefix.to_string(),
            config: config.clone(),
            blocks: blocks(prefix, config),
        };
        let bw = config.base_width;
        b.conv(&t.name("conv1"), bw, 3, 7)?;
        b.bn(&t.name("bn1"), bw, 1.0)?;
        for blk in &t.blocks {
            let p = &blk.prefix;
            match config.block {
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
        Ok(t)
    }

    fn name(&self, suffix: &str) -> String {
        format!("{}{suffix}", self.prefix)
    }
}

fn blocks(prefix: &str, t: &TrunkConfig) -> Vec<BlockSpec> {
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
                prefix: format!("{prefix}layer{}.{b}", li + 1),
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

impl Network {
    /// Trunk `t` on a normalised batch `[N, 3, H, W]` → `[N, C, H/s, W/s]` (s its output stride).
    /// BatchNorm in training takes its statistics over the whole batch.
    pub(super) fn run_trunk(&self, t: &TrunkNet, x: &Tensor, train: bool) -> Result<Tensor> {
        let (h, w) = (x.dim(2)?, x.dim(3)?);
        if h % 16 != 0 || w % 16 != 0 {
            return Err(TrainError::BadSample(format!(
                "{}trunk input {w}×{h} is not a multiple of 16",
                t.prefix
            )));
        }
        let bn = |x: &Tensor, name: &str| self.trunk_bn(x, name, train, t.config.batch_norm);
        let x = conv2d_gemm(x, self.w(&t.name("conv1.weight"))?, 2, 3)?;
        let x = bn(&x, &t.name("bn1"))?.relu()?;
        let mut x = max_pool_3x3_s2(&x)?;
        let conv = |x: &Tensor, name: &str, stride: usize| -> Result<Tensor> {
            conv2d_gemm(x, self.w(&format!("{name}.weight"))?, stride, 0)
        };
        // A 3×3 convolution with padding equal to its dilation (size-preserving at stride 1).
        let conv3x3 = |x: &Tensor, name: &str, stride: usize, dilation: usize| -> Result<Tensor> {
            let w = self.w(&format!("{name}.weight"))?;
            conv2d_gemm_dilated(x, w, stride, dilation, dilation)
        };
        for blk in &t.blocks {
            let p = &blk.prefix;
            let identity = if blk.downsample {
                let d = conv(&x, &format!("{p}.downsample.0"), blk.stride)?;
                bn(&d, &format!("{p}.downsample.1"))?
            } else {
                x.clone()
            };
            let y = match t.config.block {
                BlockKind::Basic => {
                    let y = conv3x3(&x, &format!("{p}.conv1"), blk.stride, blk.first_dilation)?;
                    let y = bn(&y, &format!("{p}.bn1"))?.relu()?;
                    let y = conv3x3(&y, &format!("{p}.conv2"), 1, blk.later_dilation)?;
                    bn(&y, &format!("{p}.bn2"))?
                }
                BlockKind::Bottleneck => {
                    let y = conv(&x, &format!("{p}.conv1"), 1)?;
                    let y = bn(&y, &format!("{p}.bn1"))?.relu()?;
                    let y = conv3x3(&y, &format!("{p}.conv2"), blk.stride, blk.first_dilation)?;
                    let y = bn(&y, &format!("{p}.bn2"))?.relu()?;
                    let y = conv(&y, &format!("{p}.conv3"), 1)?;
                    bn(&y, &format!("{p}.bn3"))?
                }
            };
            x = (y + identity)?.relu()?;
        }
        Ok(x)
    }

    /// A trunk's BatchNorm: in evaluation, the statistics its `batch_norm` setting names (what
    /// the runtime's trunk does with the same setting).
    fn trunk_bn(
        &self,
        x: &Tensor,
        name: &str,
        train: bool,
        eval_stats: BatchNormStats,
    ) -> Result<Tensor> {
        let stats = match (train, eval_stats) {
            (true, _) => BnStats::Train,
            (false, BatchNormStats::Running) => BnStats::Running,
            (false, BatchNormStats::Image) => BnStats::Image,
        };
        self.bn_with(x, name, stats)
    }
}
