//! The torchvision-style ResNet trunk cut after `layer3` (stride 16, 8 or 4): ResNet-50
//! bottlenecks for the paper's image encoder (1024 channels), or ResNet-18/34 basic blocks with any
//! base width for models small enough to train on a CPU.
//!
//! Layout (torchvision v1.5, stride on the 3×3): `conv1` 7×7/2 pad 3 + `bn1` + ReLU, max pool 3×3/2
//! pad 1, then `layer1..layer3` with strides 1, 2, 2 and widths `base·{1, 2, 4}` (× 4 out for
//! bottlenecks). A block's shortcut is `downsample.0` (1×1 conv, the block's stride) + `downsample.1`
//! (BN) whenever the stride or channel count changes. BN is folded into every conv at load; each
//! block's last conv carries the residual add and ReLU in its epilogue. With
//! `batch_norm = "image"` the BN stays apart and normalises each image with its own statistics,
//! as training does at one image per step. `output_stride = 8` keeps
//! `layer3` at stride 1 and dilates its 3×3 convolutions by 2, except the first block's first
//! (torchvision's `replace_stride_with_dilation`); `output_stride = 4` does the same to `layer2`,
//! and `layer3` then dilates by 4.

use crate::config::{BatchNormStats, BlockKind, TrunkConfig};
use crate::ops::{
    max_pool2d, max_pool2d_reference, BatchNorm, Conv2d, Conv2dParams, ConvAlgo, Epilogue,
    Pool2dParams,
};
use crate::tensor::{Nhwc, ShapeError, Tensor, TensorView, TensorViewMut};
use crate::weights::{NamedTensor, Weights, WeightsError};
use faer::Par;
use rand::{Rng, SeedableRng};
use std::sync::Mutex;

/// BN epsilon of every trunk layer (torchvision default).
pub const BN_EPS: f32 = 1e-5;
const STEM_POOL: Pool2dParams = Pool2dParams::new(3, 2, 1);

#[derive(Debug)]
struct Block {
    /// The main path: `conv1, conv2` (basic) or `conv1, conv2, conv3` (bottleneck), a ReLU after
    /// each but the last, which takes the shortcut and ReLU in its epilogue.
    convs: Vec<NormConv>,
    downsample: Option<NormConv>,
}

/// A trunk convolution with its BatchNorm: folded into the weights (running statistics), or kept
/// apart to normalise each image with its own statistics.
#[derive(Debug)]
struct NormConv {
    conv: Conv2d,
    image_bn: Option<Box<BatchNorm>>,
}

impl NormConv {
    fn output_shape(&self, input: Nhwc) -> Result<Nhwc, ShapeError> {
        self.conv.output_shape(input)
    }
    fn params(&self) -> &Conv2dParams {
        self.conv.params()
    }
    fn forward(
        &self,
        x: TensorView<'_>,
        mut y: TensorViewMut<'_>,
        e: Epilogue<'_>,
        par: Par,
        reference: bool,
    ) -> Result<(), ShapeError> {
        match (&self.image_bn, reference) {
            (None, false) => self.conv.forward(x, y, e, par),
            (None, true) => self.conv.forward_reference(x, y, e),
            (Some(bn), false) => {
                self.conv.forward(x, y.rb_mut(), Epilogue::NONE, par)?;
                bn.apply_image_stats(y, e, par)
            }
            (Some(bn), true) => {
                self.conv.forward_reference(x, y.rb_mut(), Epilogue::NONE)?;
                bn.apply_image_stats_reference(y, e)
            }
        }
    }
}

/// One conv of the trunk as torchvision names it: `{prefix}{conv}.weight` and the BN `{prefix}{bn}.*`.
struct ConvSpec {
    conv: String,
    bn: String,
    params: Conv2dParams,
}

/// The trunk's convolutions in order, grouped per block (the stem first), with torchvision names.
fn layout(config: &TrunkConfig) -> Vec<Vec<ConvSpec>> {
    let base = config.base_width;
    let expansion = match config.block {
        BlockKind::Basic => 1,
        BlockKind::Bottleneck => 4,
    };
    let spec = |conv: String, bn: String, params| ConvSpec { conv, bn, params };
    let mut out = vec![vec![spec(
        "conv1".into(),
        "bn1".into(),
        Conv2dParams::new(3, base, 7).stride(2).padding(3),
    )]];
    let mut in_c = base;
    for (li, &blocks) in config.layers.iter().enumerate() {
        let planes = base << li;
        for bi in 0..blocks {
            let g = config.block_geometry(li, bi);
            let (s, d1, d2) = (g.stride, g.first_dilation, g.later_dilation);
            let p = format!("layer{}.{bi}.", li + 1);
            let name = |what: &str| format!("{p}{what}");
            let mut block = match config.block {
                BlockKind::Basic => vec![
                    spec(
                        name("conv1"),
                        name("bn1"),
                        Conv2dParams::new(in_c, planes, 3)
                            .stride(s)
                            .padding(d1)
                            .dilation(d1),
                    ),
                    spec(
                        name("conv2"),
                        name("bn2"),
                        Conv2dParams::new(planes, planes, 3)
                            .padding(d2)
                            .dilation(d2),
                    ),
                ],
                BlockKind::Bottleneck => vec![
                    spec(
                        name("conv1"),
                        name("bn1"),
                        Conv2dParams::new(in_c, planes, 1),
                    ),
                    spec(
                        name("conv2"),
                        name("bn2"),
                        Conv2dParams::new(planes, planes, 3)
                            .stride(s)
                            .padding(d1)
                            .dilation(d1),
                    ),
                    spec(
                        name("conv3"),
                        name("bn3"),
                        Conv2dParams::new(planes, planes * expansion, 1),
                    ),
                ],
            };
            if s != 1 || in_c != planes * expansion {
                block.push(spec(
                    name("downsample.0"),
                    name("downsample.1"),
                    Conv2dParams::new(in_c, planes * expansion, 1).stride(s),
                ));
            }
            out.push(block);
            in_c = planes * expansion;
        }
    }
    out
}

fn oihw(p: &Conv2dParams) -> Vec<usize> {
    vec![p.out_channels, p.in_channels, p.kernel[0], p.kernel[1]]
}

/// A ResNet trunk with BN folded in, ready for inference.
#[derive(Debug)]
pub struct Trunk {
    config: TrunkConfig,
    stem: NormConv,
    blocks: Vec<Block>,
    /// Reused activation buffers (four per forward pass), so repeated calls do not page-fault.
    buffers: Mutex<Vec<Vec<f32>>>,
}

impl Trunk {
    /// Builds from torchvision-named tensors `{prefix}conv1.weight`, ... Takes exactly the trunk's
    /// tensors from `weights`; call [`Weights::finish`] afterwards to reject leftovers.
    pub fn new(
        config: &TrunkConfig,
        weights: &mut Weights,
        prefix: &str,
    ) -> Result<Self, WeightsError> {
        let image_stats = config.batch_norm == BatchNormStats::Image;
        let mut load = |s: &ConvSpec| -> Result<NormConv, WeightsError> {
            let c = s.params.out_channels;
            let w = weights.take(&format!("{prefix}{}.weight", s.conv), &oihw(&s.params))?;
            let bn_name = |f: &str| format!("{prefix}{}.{f}", s.bn);
            let bn = BatchNorm {
                weight: weights.take(&bn_name("weight"), &[c])?,
                bias: weights.take(&bn_name("bias"), &[c])?,
                running_mean: weights.take(&bn_name("running_mean"), &[c])?,
                running_var: weights.take(&bn_name("running_var"), &[c])?,
                eps: BN_EPS,
            };
            if let Some(v) = bn.running_var.iter().find(|v| v.is_nan() || **v < 0.0) {
                return Err(WeightsError::Invalid {
                    name: bn_name("running_var"),
                    reason: format!("holds {v}; variances must be non-negative"),
                });
            }
            let folded = (!image_stats).then_some(&bn);
            let conv =
                Conv2d::new(s.params, &w, None, folded).map_err(|e| WeightsError::Invalid {
                    name: format!("{prefix}{}.weight", s.conv),
                    reason: e.to_string(),
                })?;
            Ok(NormConv {
                conv,
                image_bn: image_stats.then(|| Box::new(bn)),
            })
        };
        let mut groups = layout(config).into_iter();
        let stem = load(&groups.next().expect("layout starts with the stem")[0])?;
        let mut blocks = Vec::new();
        for g in groups {
            let mut convs = g
                .iter()
                .map(&mut load)
                .collect::<Result<Vec<_>, _>>()?
                .into_iter();
            let main = match config.block {
                BlockKind::Basic => 2,
                BlockKind::Bottleneck => 3,
            };
            let main = (0..main)
                .map(|_| convs.next().expect("layout and block kind agree"))
                .collect();
            blocks.push(Block {
                convs: main,
                downsample: convs.next(),
            });
        }
        Ok(Self {
            config: config.clone(),
            stem,
            blocks,
            buffers: Mutex::new(Vec::new()),
        })
    }

    /// Seeded He-style random weights with plausible BN statistics, in torchvision names (no prefix).
    /// The last BN of each block gets a small γ so that the residual stream stays O(1) deep into the
    /// trunk, as in a trained network.
    pub fn random_weights(config: &TrunkConfig, seed: u64) -> Vec<NamedTensor> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        for group in layout(config) {
            let last_main = group
                .iter()
                .filter(|s| !s.conv.contains("downsample"))
                .count()
                - 1;
            for (i, s) in group.iter().enumerate() {
                let p = &s.params;
                let fan_in = (p.in_channels * p.kernel[0] * p.kernel[1]) as f32;
                let std = (2.0 / fan_in).sqrt();
                let w = (0..p.weight_len())
                    .map(|_| std * normal(&mut rng))
                    .collect();
                out.push(NamedTensor::new(format!("{}.weight", s.conv), oihw(p), w));
                let c = p.out_channels;
                let residual_end =
                    group.len() > 1 && (i == last_main || s.conv.contains("downsample"));
                let (g0, g1) = if residual_end { (0.2, 0.5) } else { (0.8, 1.2) };
                let mut uni = |lo: f32, hi: f32| -> Vec<f32> {
                    (0..c)
                        .map(|_| lo + (hi - lo) * rng.random::<f32>())
                        .collect()
                };
                let gamma = uni(g0, g1);
                let beta = uni(-0.1, 0.1);
                let mean = uni(-0.1, 0.1);
                let var = uni(0.8, 1.2);
                for (f, v) in [
                    ("weight", gamma),
                    ("bias", beta),
                    ("running_mean", mean),
                    ("running_var", var),
                ] {
                    out.push(NamedTensor::new(format!("{}.{f}", s.bn), vec![c], v));
                }
            }
        }
        out
    }

    /// A trunk with [`Trunk::random_weights`].
    pub fn random(config: &TrunkConfig, seed: u64) -> Self {
        let mut w = Weights::from_tensors("random", Self::random_weights(config, seed))
            .expect("random weights are well-formed");
        let t = Self::new(config, &mut w, "").expect("random weights match the layout");
        w.finish().expect("random weights hold only trunk tensors");
        t
    }

    /// The same trunk with every convolution that runs by Winograd computed by `algo` instead
    /// (benchmarks time both in one run).
    pub fn with_conv3x3(mut self, algo: ConvAlgo) -> Result<Self, ShapeError> {
        let convs = self.blocks.iter_mut().flat_map(|b| b.convs.iter_mut());
        for nc in std::iter::once(&mut self.stem).chain(convs) {
            if nc.conv.algo() == ConvAlgo::Winograd {
                nc.conv = nc.conv.clone().with_algo(algo)?;
            }
        }
        Ok(self)
    }

    /// The same trunk with every GEMM on faer rather than this CPU's packed kernel: what the
    /// kernel gains (`bench trunk`).
    pub fn with_faer_gemm(mut self) -> Self {
        let convs = self
            .blocks
            .iter_mut()
            .flat_map(|b| b.convs.iter_mut().chain(b.downsample.as_mut()));
        for nc in std::iter::once(&mut self.stem).chain(convs) {
            nc.conv = nc.conv.clone().with_faer_gemm();
        }
        self
    }

    /// Whether any of its convolutions runs on this CPU's packed GEMM kernel.
    pub fn packed_gemm(&self) -> bool {
        let mut convs = self
            .blocks
            .iter()
            .flat_map(|b| b.convs.iter().chain(b.downsample.as_ref()));
        self.stem.conv.packed_gemm() || convs.any(|nc| nc.conv.packed_gemm())
    }

    pub fn config(&self) -> &TrunkConfig {
        &self.config
    }

    /// The output shape (`H/16`-ish × `W/16`-ish × out channels) for an input shape.
    pub fn output_shape(&self, input: Nhwc) -> Result<Nhwc, ShapeError> {
        let mut s = self.stem.output_shape(check_input(input)?)?;
        s = STEM_POOL.output_shape(s)?;
        for b in &self.blocks {
            for c in &b.convs {
                s = c.output_shape(s)?;
            }
        }
        Ok(s)
    }

    /// Multiply-accumulates of one forward pass.
    pub fn macs(&self, input: Nhwc) -> Result<u64, ShapeError> {
        let mut total = 0;
        let mut count = |c: &NormConv, s: Nhwc| -> Result<Nhwc, ShapeError> {
            let o = c.output_shape(s)?;
            total += c.params().macs(o);
            Ok(o)
        };
        let mut s = count(&self.stem, check_input(input)?)?;
        s = STEM_POOL.output_shape(s)?;
        for b in &self.blocks {
            if let Some(d) = &b.downsample {
                count(d, s)?;
            }
            for c in &b.convs {
                s = count(c, s)?;
            }
        }
        Ok(total)
    }

    /// Fast forward pass: `input` is 1..N × H × W × 3, RGB normalised with ImageNet mean/std.
    pub fn forward(&self, input: TensorView<'_>, par: Par) -> Result<Tensor, ShapeError> {
        let mut out = Tensor::zeros(self.output_shape(input.shape())?);
        self.forward_into(input, out.view_mut(), par)?;
        Ok(out)
    }

    /// Fast forward pass into a caller's buffer (e.g. a loaned shared-memory sample).
    pub fn forward_into(
        &self,
        input: TensorView<'_>,
        output: TensorViewMut<'_>,
        par: Par,
    ) -> Result<(), ShapeError> {
        let want = self.output_shape(input.shape())?;
        ShapeError::expect_eq("trunk", "output shape", want, output.shape())?;
        let mut guard = self.buffers.try_lock().ok();
        let mut local = Vec::new();
        let bufs: &mut Vec<Vec<f32>> = match guard.as_deref_mut() {
            Some(b) => b,
            None => &mut local, // another thread is running this trunk: use private buffers
        };
        bufs.resize_with(4, Vec::new);
        self.run(input, output, par, bufs, false)
    }

    /// Reference forward pass: the naive op references on the folded weights.
    pub fn forward_reference(&self, input: TensorView<'_>) -> Result<Tensor, ShapeError> {
        let mut out = Tensor::zeros(self.output_shape(input.shape())?);
        let mut bufs = vec![Vec::new(); 4];
        self.run(input, out.view_mut(), Par::Seq, &mut bufs, true)?;
        Ok(out)
    }

    fn run(
        &self,
        input: TensorView<'_>,
        mut output: TensorViewMut<'_>,
        par: Par,
        bufs: &mut [Vec<f32>],
        reference: bool,
    ) -> Result<(), ShapeError> {
        let conv = |c: &NormConv, x: TensorView<'_>, y: TensorViewMut<'_>, e: Epilogue<'_>| {
            c.forward(x, y, e, par, reference)
        };
        let [a, b, c, d] = bufs else {
            unreachable!("four buffers")
        };
        // Stem into `b`, pool into `a`: `a` then always holds the current activation.
        let s1 = self.stem.output_shape(input.shape())?;
        conv(&self.stem, input, view_mut(b, s1), Epilogue::RELU)?;
        let mut s = STEM_POOL.output_shape(s1)?;
        if reference {
            max_pool2d_reference(view(b, s1), view_mut(a, s), STEM_POOL)?;
        } else {
            max_pool2d(view(b, s1), view_mut(a, s), STEM_POOL, par)?;
        }
        let n_blocks = self.blocks.len();
        for (i, blk) in self.blocks.iter().enumerate() {
            let x = s;
            let last = i + 1 == n_blocks;
            let (last_conv, inner) = blk.convs.split_last().expect("a block has convolutions");
            let (first, middle) = inner.split_first().expect("a block has two or more");
            // The main path ping-pongs through `b` and `c`, its current activation kept in `b`.
            let mut t = first.output_shape(x)?;
            conv(first, view(a, x), view_mut(b, t), Epilogue::RELU)?;
            for m in middle {
                let o = m.output_shape(t)?;
                conv(m, view(b, t), view_mut(c, o), Epilogue::RELU)?;
                std::mem::swap(b, c);
                t = o;
            }
            s = last_conv.output_shape(t)?;
            let res = shortcut(&blk.downsample, a, x, d, s, &conv)?;
            let dst = if last {
                output.rb_mut()
            } else {
                view_mut(c, s)
            };
            conv(last_conv, view(b, t), dst, Epilogue::residual_relu(res))?;
            // The block's output (in `c`) becomes the next block's input.
            std::mem::swap(a, c);
        }
        if n_blocks == 0 {
            output.data_mut().copy_from_slice(view(a, s).data());
        }
        Ok(())
    }
}

/// The block's shortcut: the input itself, or its 1×1 downsample written into `d`.
fn shortcut<'a>(
    downsample: &Option<NormConv>,
    a: &'a [f32],
    x: Nhwc,
    d: &'a mut Vec<f32>,
    s: Nhwc,
    conv: &impl Fn(&NormConv, TensorView<'_>, TensorViewMut<'_>, Epilogue<'_>) -> Result<(), ShapeError>,
) -> Result<TensorView<'a>, ShapeError> {
    match downsample {
        Some(ds) => {
            conv(ds, view(a, x), view_mut(d, s), Epilogue::NONE)?;
            Ok(view(d, s))
        }
        None => Ok(view(a, x)),
    }
}

fn check_input(input: Nhwc) -> Result<Nhwc, ShapeError> {
    ShapeError::expect_eq("trunk", "input channels", 3, input.c)?;
    Ok(input)
}

fn view(buf: &[f32], s: Nhwc) -> TensorView<'_> {
    TensorView::new(&buf[..s.len()], s).expect("slice has the shape's length")
}

fn view_mut(buf: &mut Vec<f32>, s: Nhwc) -> TensorViewMut<'_> {
    if buf.len() < s.len() {
        buf.resize(s.len(), 0.0);
    }
    TensorViewMut::new(&mut buf[..s.len()], s).expect("slice has the shape's length")
}

/// A standard normal sample (Box-Muller).
fn normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random::<f32>().max(1e-12);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}
