//! The paper-faithful ROI head: torchvision's ResNet `layer4` run on each 7×7 ROI, global mean pool,
//! then the class and box layers on its channels.
//!
//! Layout: `layer4` has as many blocks as `layer1` (ResNet-18: 2, ResNet-34/50: 3), the block type of
//! the trunk, width `8·base_width`, stride 2 in its first block (on the 3×3, torchvision v1.5), and a
//! `downsample` (1×1 stride 2 + BN) on the first block. Names: `roi_head.layer4.{b}.conv1.weight`,
//! `roi_head.layer4.{b}.bn1.*`, ..., `roi_head.layer4.0.downsample.{0,1}.*`.
//!
//! ROI Align runs on F = W'·Fc. Only the first block's `conv1` and `downsample` read F, both linear
//! before their BN, so W' is folded into their input channels once per query and ROI Align runs on
//! Fc directly (ROI Align commutes with a per-pixel linear map).

use crate::error::DetectorError;
use crate::fusion::fold_into;
use faer::Par;
use sketchgrasp_model::config::{BlockKind, ModelConfig};
use sketchgrasp_model::ops::{global_mean_pool, BatchNorm, Conv2d, Conv2dParams, Epilogue};
use sketchgrasp_model::{Nhwc, Tensor, TensorView, Weights};

const BN_EPS: f32 = 1e-5;

/// One convolution + BN of layer4: torchvision names, geometry.
#[derive(Clone, Debug)]
pub struct ConvSpec {
    pub conv: String,
    pub bn: String,
    pub params: Conv2dParams,
}

/// Blocks of layer4 (each a list of convs: main path in order, then the downsample if any).
pub fn layout(cfg: &ModelConfig) -> Vec<Vec<ConvSpec>> {
    let t = &cfg.trunk;
    let width = 8 * t.base_width;
    let (expansion, kind) = match t.block {
        BlockKind::Basic => (1, BlockKind::Basic),
        BlockKind::Bottleneck => (4, BlockKind::Bottleneck),
    };
    let out_c = width * expansion;
    let mut in_c = cfg.feature_channels();
    let mut blocks = Vec::new();
    for b in 0..t.layers[0] {
        let s = if b == 0 { 2 } else { 1 };
        let p = |n: &str| format!("roi_head.layer4.{b}.{n}");
        let spec = |conv: String, bn: String, params| ConvSpec { conv, bn, params };
        let mut convs = match kind {
            BlockKind::Basic => vec![
                spec(
                    p("conv1"),
                    p("bn1"),
                    Conv2dParams::new(in_c, width, 3).stride(s).padding(1),
                ),
                spec(
                    p("conv2"),
                    p("bn2"),
                    Conv2dParams::new(width, width, 3).padding(1),
                ),
            ],
            BlockKind::Bottleneck => vec![
                spec(p("conv1"), p("bn1"), Conv2dParams::new(in_c, width, 1)),
                spec(
                    p("conv2"),
                    p("bn2"),
                    Conv2dParams::new(width, width, 3).stride(s).padding(1),
                ),
                spec(p("conv3"), p("bn3"), Conv2dParams::new(width, out_c, 1)),
            ],
        };
        if b == 0 {
            convs.push(spec(
                p("downsample.0"),
                p("downsample.1"),
                Conv2dParams::new(in_c, out_c, 1).stride(2),
            ));
        }
        blocks.push(convs);
        in_c = out_c;
    }
    blocks
}

/// Channels of layer4's output.
pub fn out_channels(cfg: &ModelConfig) -> usize {
    let e = match cfg.trunk.block {
        BlockKind::Basic => 1,
        BlockKind::Bottleneck => 4,
    };
    8 * cfg.trunk.base_width * e
}

/// Names and shapes of layer4's tensors, in [`layout`] order.
pub fn specs(cfg: &ModelConfig) -> Vec<(String, Vec<usize>)> {
    let mut v = Vec::new();
    for s in layout(cfg).iter().flatten() {
        let p = &s.params;
        v.push((
            format!("{}.weight", s.conv),
            vec![p.out_channels, p.in_channels, p.kernel[0], p.kernel[1]],
        ));
        for f in ["weight", "bias", "running_mean", "running_var"] {
            v.push((format!("{}.{f}", s.bn), vec![p.out_channels]));
        }
    }
    v
}

/// A conv whose input is F: raw weights kept so that W' can be folded in per query.
#[derive(Clone, Debug)]
struct FoldableConv {
    params: Conv2dParams,
    weight_oihw: Vec<f32>,
    bn: BatchNorm,
}

impl FoldableConv {
    /// The conv on Fc: every tap's `O × C` matrix times W'; BN folded after.
    fn fold(&self, fused: &[f32], c: usize, par: Par) -> Result<Conv2d, DetectorError> {
        let p = &self.params;
        let (o, taps) = (p.out_channels, p.kernel[0] * p.kernel[1]);
        let mut folded = vec![0.0; self.weight_oihw.len()];
        for t in 0..taps {
            let tap: Vec<f32> = (0..o * c).map(|j| self.weight_oihw[j * taps + t]).collect();
            let f = fold_into(&tap, fused, c, par);
            for (j, v) in f.into_iter().enumerate() {
                folded[j * taps + t] = v;
            }
        }
        Ok(Conv2d::new(*p, &folded, None, Some(&self.bn))?)
    }
}

#[derive(Clone, Debug)]
struct Block {
    /// The main path; in block 0 the first conv reads F and is folded per query (`None` here).
    convs: Vec<Option<Conv2d>>,
    downsample: bool,
}

/// Per query: block 0's F-reading convs with W' folded in.
#[derive(Clone, Debug)]
pub struct FoldedLayer4 {
    conv1: Conv2d,
    downsample: Conv2d,
}

/// layer4 + mean pool, ready for inference.
#[derive(Clone, Debug)]
pub struct Layer4 {
    channels: usize,
    first: FoldableConv,
    down: FoldableConv,
    blocks: Vec<Block>,
    out_channels: usize,
}

impl Layer4 {
    pub fn new(cfg: &ModelConfig, weights: &mut Weights) -> Result<Self, DetectorError> {
        let mut first = None;
        let mut down = None;
        let mut blocks = Vec::new();
        for (b, convs) in layout(cfg).into_iter().enumerate() {
            let mut main = Vec::new();
            let mut has_down = false;
            for (i, s) in convs.iter().enumerate() {
                let p = &s.params;
                let c = p.out_channels;
                let w = weights.take(
                    &format!("{}.weight", s.conv),
                    &[c, p.in_channels, p.kernel[0], p.kernel[1]],
                )?;
                let mut bnt = |f: &str| weights.take(&format!("{}.{f}", s.bn), &[c]);
                let bn = BatchNorm {
                    weight: bnt("weight")?,
                    bias: bnt("bias")?,
                    running_mean: bnt("running_mean")?,
                    running_var: bnt("running_var")?,
                    eps: BN_EPS,
                };
                let is_down = s.conv.contains("downsample");
                if b == 0 && (i == 0 || is_down) {
                    let f = FoldableConv {
                        params: *p,
                        weight_oihw: w,
                        bn,
                    };
                    if is_down {
                        down = Some(f);
                        has_down = true;
                    } else {
                        first = Some(f);
                        main.push(None);
                    }
                } else if is_down {
                    return Err(DetectorError::Unsupported {
                        what: s.conv.clone(),
                        why: "only layer4's first block has a downsample".into(),
                    });
                } else {
                    main.push(Some(Conv2d::new(*p, &w, None, Some(&bn))?));
                }
            }
            blocks.push(Block {
                convs: main,
                downsample: has_down,
            });
        }
        Ok(Self {
            channels: cfg.feature_channels(),
            first: first.expect("layer4 has a first block"),
            down: down.expect("layer4's first block has a downsample"),
            blocks,
            out_channels: out_channels(cfg),
        })
    }

    pub fn out_channels(&self) -> usize {
        self.out_channels
    }

    pub fn fold(&self, fused: &[f32], par: Par) -> Result<FoldedLayer4, DetectorError> {
        Ok(FoldedLayer4 {
            conv1: self.first.fold(fused, self.channels, par)?,
            downsample: self.down.fold(fused, self.channels, par)?,
        })
    }

    fn run(
        conv: &Conv2d,
        x: TensorView<'_>,
        ep: Epilogue<'_>,
        par: Par,
    ) -> Result<Tensor, DetectorError> {
        let mut out = Tensor::zeros(conv.output_shape(x.shape())?);
        conv.forward(x, out.view_mut(), ep, par)?;
        Ok(out)
    }

    /// ROI features aligned on Fc (`n × P × P × C`) → pooled layer4 features `n × out_channels`.
    pub fn forward(
        &self,
        q: &FoldedLayer4,
        rois: TensorView<'_>,
        par: Par,
    ) -> Result<Vec<f32>, DetectorError> {
        if rois.shape().n == 0 {
            return Ok(Vec::new());
        }
        let mut x: Option<Tensor> = None;
        for (b, block) in self.blocks.iter().enumerate() {
            let input = x.as_ref().map_or(rois, |t| t.view());
            let shortcut = if block.downsample {
                Some(Self::run(&q.downsample, input, Epilogue::NONE, par)?)
            } else {
                None
            };
            let n = block.convs.len();
            let mut y: Option<Tensor> = None;
            for (i, conv) in block.convs.iter().enumerate() {
                let conv = match conv {
                    Some(c) => c,
                    None => &q.conv1,
                };
                let src = y.as_ref().map_or(input, |t| t.view());
                let out = if i + 1 == n {
                    let res = shortcut.as_ref().map_or(input, |t| t.view());
                    Self::run(conv, src, Epilogue::residual_relu(res), par)?
                } else {
                    Self::run(conv, src, Epilogue::RELU, par)?
                };
                y = Some(out);
            }
            debug_assert!(b > 0 || block.downsample);
            x = y;
        }
        let x = x.expect("layer4 has blocks");
        Ok(global_mean_pool(x.view())?.into_vec())
    }
}

/// Shape of `n` ROIs of side `p` on `c` channels.
pub fn roi_shape(n: usize, p: usize, c: usize) -> Nhwc {
    Nhwc::new(n, p, p, c)
}
