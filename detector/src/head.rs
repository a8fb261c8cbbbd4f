//! The grasp head on Fc: fusion (folded), RPN, ROI head; each stage callable on its own.
//!
//! Per sketch, [`GraspHead::fold_query`] turns Fs into a [`FoldedQuery`] (see [`crate::fusion`]).
//! Per frame, on Fc (`1 × H × W × C`, NHWC, read in place):
//!
//! 1. [`GraspHead::rpn_forward`]: 3×3 conv (folded weights) + bias + ReLU → `M` channels, then one GEMM
//!    for the `A` objectness logits and `4A` deltas per cell.
//! 2. [`GraspHead::proposals`]: decode every anchor, keep the `pre_nms_top_n` best logits, clip, drop
//!    boxes smaller than `min_size`, NMS at `nms_threshold`, keep `post_nms_top_n`.
//! 3. [`GraspHead::roi_reduce`] and [`GraspHead::roi_align`]: the light head's 1×1 reduction is linear,
//!    so it runs on Fc with the folded weight (no bias) before ROI Align, and the bias and ReLU after:
//!    exactly `ReLU(reduce(ROIAlign(F)))`, the order the config's table fixes, at a quarter of the
//!    channels to align.
//! 4. [`GraspHead::roi_predict`]: fc6 + ReLU, fc7 + ReLU, class logits and class-specific deltas.
//! 5. [`crate::decode::decode_grasps`].

use crate::anchors::grid_anchors;
use crate::boxes::{decode, nms, BoxXyxy};
use crate::error::DetectorError;
use crate::fusion::{fold_into, fuse_weights};
use crate::layer4::{self, FoldedLayer4, Layer4};
use crate::linalg::{bias_act, linear, matmul_nt, split_taps};
use crate::roi_align::{roi_align, RoiAlignParams};
use faer::Par;
use rand::{Rng, SeedableRng};
use sketchgrasp_model::config::{ModelConfig, RoiHeadKind};
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_model::ops::{Conv2d, Conv2dParams, Epilogue};
use sketchgrasp_model::{NamedTensor, Nhwc, Tensor, TensorView, Weights};

/// Names and PyTorch shapes of the light head's tensors, in load order (config.rs's table).
pub fn head_tensor_specs(cfg: &ModelConfig) -> Result<Vec<(String, Vec<usize>)>, DetectorError> {
    let c = cfg.feature_channels();
    let m = cfg.rpn.mid_channels;
    let a = cfg.rpn.num_anchors();
    let r = &cfg.roi_head;
    let (rc, f, k, p) = (r.reduce_channels, r.fc_width, r.num_classes, r.pool_size);
    let s = |n: &str, shape: &[usize]| (n.to_string(), shape.to_vec());
    let mut v = vec![
        s("fusion.weight", &[c, 2 * c, 1, 1]),
        s("rpn.conv.weight", &[m, c, 3, 3]),
        s("rpn.conv.bias", &[m]),
        s("rpn.cls_logits.weight", &[a, m, 1, 1]),
        s("rpn.cls_logits.bias", &[a]),
        s("rpn.bbox_pred.weight", &[4 * a, m, 1, 1]),
        s("rpn.bbox_pred.bias", &[4 * a]),
    ];
    let f = match r.kind {
        RoiHeadKind::Light => {
            v.extend([
                s("roi_head.reduce.weight", &[rc, c, 1, 1]),
                s("roi_head.reduce.bias", &[rc]),
                s("roi_head.fc6.weight", &[f, rc * p * p]),
                s("roi_head.fc6.bias", &[f]),
                s("roi_head.fc7.weight", &[f, f]),
                s("roi_head.fc7.bias", &[f]),
            ]);
            f
        }
        RoiHeadKind::Layer4 => {
            v.extend(layer4::specs(cfg));
            layer4::out_channels(cfg)
        }
    };
    v.extend([
        s("roi_head.cls_score.weight", &[k, f]),
        s("roi_head.cls_score.bias", &[k]),
        s("roi_head.bbox_pred.weight", &[4 * k, f]),
        s("roi_head.bbox_pred.bias", &[4 * k]),
    ]);
    Ok(v)
}

fn normal(rng: &mut impl Rng) -> f32 {
    // Box-Muller; `1 − u` keeps the logarithm finite.
    let u: f32 = 1.0 - rng.random::<f32>();
    let v: f32 = rng.random();
    (-2.0 * u.ln()).sqrt() * (2.0 * std::f32::consts::PI * v).cos()
}

/// Seeded random head tensors: He-normal weights (std 0.01 / 0.001 for the score and delta layers,
/// as torchvision initialises them), small non-zero biases so that every bias path is exercised.
pub fn random_head_tensors(
    cfg: &ModelConfig,
    seed: u64,
) -> Result<Vec<NamedTensor>, DetectorError> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for (name, shape) in head_tensor_specs(cfg)? {
        let len: usize = shape.iter().product();
        let is_bn = name.contains(".bn") || name.contains("downsample.1");
        let data: Vec<f32> = if name.ends_with(".bias") && !is_bn {
            (0..len).map(|_| rng.random_range(-0.05..0.05)).collect()
        } else {
            let fan_in: usize = shape[1..].iter().product();
            let std = if name.contains(".bn") || name.contains("downsample.1") {
                // BatchNorm: γ near 1, β and the mean near 0, variance near 1.
                let v: Vec<f32> = (0..len)
                    .map(|_| {
                        let u = rng.random_range(-0.1f32..0.1);
                        if name.ends_with(".weight") || name.ends_with("running_var") {
                            1.0 + u
                        } else {
                            u
                        }
                    })
                    .collect();
                out.push(NamedTensor::new(name, shape, v));
                continue;
            } else if name.starts_with("rpn.cls") || name.contains("cls_score") {
                0.01
            } else if name.contains("bbox_pred") {
                0.001
            } else if name == "fusion.weight" {
                (1.0 / fan_in as f32).sqrt()
            } else {
                (2.0 / fan_in as f32).sqrt()
            };
            (0..len).map(|_| std * normal(&mut rng)).collect()
        };
        out.push(NamedTensor::new(name, shape, data));
    }
    Ok(out)
}

/// A 3×3, padding-1 convolution from nine `M × C` tap matrices (`t = ky·3 + kx`) and its bias.
fn rpn_conv(taps: &[Vec<f32>], c: usize, m: usize, bias: &[f32]) -> Result<Conv2d, DetectorError> {
    let mut oihw = vec![0.0f32; m * c * 9];
    for (t, tap) in taps.iter().enumerate() {
        for o in 0..m {
            for i in 0..c {
                oihw[(o * c + i) * 9 + t] = tap[o * c + i];
            }
        }
    }
    Conv2d::new(
        Conv2dParams::new(c, m, 3).padding(1),
        &oihw,
        Some(bias),
        None,
    )
    .map_err(DetectorError::from)
}

/// What Fs becomes once per sketch: the fusion folded into the RPN conv taps and the ROI reduction.
#[derive(Clone, Debug)]
pub struct FoldedQuery {
    channels: usize,
    /// The RPN's 3×3 convolution with the fusion folded in, its bias and ReLU: the trunk's
    /// fast convolution (Winograd where it applies).
    rpn_conv: Conv2d,
    roi: RoiFold,
}

#[derive(Clone, Debug)]
enum RoiFold {
    /// The light head's reduction on Fc, `R × C`.
    Light(Vec<f32>),
    Layer4(Box<FoldedLayer4>),
}

impl FoldedQuery {
    pub fn channels(&self) -> usize {
        self.channels
    }
}

/// The RPN's dense outputs on an `h × w` feature map.
#[derive(Clone, Debug, PartialEq)]
pub struct RpnMaps {
    pub h: usize,
    pub w: usize,
    /// `h·w × A` objectness logits (pixel-major, anchor `a` at column `a`).
    pub objectness: Vec<f32>,
    /// `h·w × 4A` deltas (anchor `a` at columns `4a..4a+4`).
    pub deltas: Vec<f32>,
}

/// Proposals after NMS, best first, with their objectness probabilities (sigmoid of the logit).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Proposals {
    pub boxes: Vec<BoxXyxy>,
    pub scores: Vec<f32>,
}

/// The ROI head's outputs for `n` proposals.
#[derive(Clone, Debug, PartialEq)]
pub struct RoiOutput {
    /// `n × K`.
    pub class_logits: Vec<f32>,
    /// `n × 4K`.
    pub box_deltas: Vec<f32>,
}

/// Every intermediate of one [`GraspHead::detect_staged`] call, for parity tests and debugging.
#[derive(Clone, Debug)]
pub struct Detection {
    pub rpn: RpnMaps,
    pub proposals: Proposals,
    pub roi: RoiOutput,
    pub grasps: Vec<Grasp>,
}

#[derive(Debug)]
enum RoiWeights {
    Light {
        reduce_w: Vec<f32>,
        reduce_b: Vec<f32>,
        /// fc6 with its input columns permuted from PyTorch's `(c·P + y)·P + x` to our NHWC
        /// `(y·P + x)·R + c`, so that aligned features are used as they lie.
        fc6_w: Vec<f32>,
        fc6_b: Vec<f32>,
        fc7_w: Vec<f32>,
        fc7_b: Vec<f32>,
    },
    Layer4(Box<Layer4>),
}

/// The fusion, RPN and ROI head (light or layer4), with weights rearranged for the fast path.
#[derive(Debug)]
pub struct GraspHead {
    cfg: ModelConfig,
    channels: usize,
    fusion: Vec<f32>,
    rpn_taps: Vec<Vec<f32>>,
    rpn_conv_b: Vec<f32>,
    /// `[cls (A rows); bbox (4A rows)] × M`: both 1×1 heads in one GEMM.
    rpn_out_w: Vec<f32>,
    rpn_out_b: Vec<f32>,
    roi: RoiWeights,
    /// `[cls (K rows); bbox (4K rows)] × F`.
    pred_w: Vec<f32>,
    pred_b: Vec<f32>,
    par: Par,
}

impl GraspHead {
    /// Takes the head's tensors (names in config.rs) from `weights`; leaves the rest for the caller.
    pub fn new(cfg: &ModelConfig, weights: &mut Weights) -> Result<Self, DetectorError> {
        let specs = head_tensor_specs(cfg)?;
        let mut t = Vec::new();
        for (name, shape) in &specs {
            if !name.contains("layer4") {
                t.push(weights.take(name, shape)?);
            }
        }
        let mut t = t.into_iter();
        let mut next = || t.next().expect("one tensor per spec");
        let c = cfg.feature_channels();
        let m = cfg.rpn.mid_channels;
        let r = &cfg.roi_head;
        let (rc, p) = (r.reduce_channels, r.pool_size);
        let fusion = next();
        let rpn_taps = split_taps(&next(), m, c);
        let rpn_conv_b = next();
        let (mut rpn_out_w, mut rpn_out_b) = (next(), next());
        rpn_out_w.extend(next());
        rpn_out_b.extend(next());
        let roi = match r.kind {
            RoiHeadKind::Light => {
                let (reduce_w, reduce_b) = (next(), next());
                let fc6_torch = next();
                let fc6_b = next();
                let f = fc6_b.len();
                let mut fc6_w = vec![0.0; fc6_torch.len()];
                for o in 0..f {
                    let (src, dst) = (&fc6_torch[o * rc * p * p..], &mut fc6_w[o * rc * p * p..]);
                    for ch in 0..rc {
                        for y in 0..p {
                            for x in 0..p {
                                dst[(y * p + x) * rc + ch] = src[(ch * p + y) * p + x];
                            }
                        }
                    }
                }
                let (fc7_w, fc7_b) = (next(), next());
                RoiWeights::Light {
                    reduce_w,
                    reduce_b,
                    fc6_w,
                    fc6_b,
                    fc7_w,
                    fc7_b,
                }
            }
            RoiHeadKind::Layer4 => RoiWeights::Layer4(Box::new(Layer4::new(cfg, weights)?)),
        };
        let (mut pred_w, mut pred_b) = (next(), next());
        pred_w.extend(next());
        pred_b.extend(next());
        Ok(Self {
            cfg: cfg.clone(),
            channels: c,
            fusion,
            rpn_taps,
            rpn_conv_b,
            rpn_out_w,
            rpn_out_b,
            roi,
            pred_w,
            pred_b,
            par: Par::rayon(0),
        })
    }

    /// A head with [`random_head_tensors`].
    pub fn random(cfg: &ModelConfig, seed: u64) -> Result<Self, DetectorError> {
        let mut w = Weights::from_tensors("random", random_head_tensors(cfg, seed)?)?;
        let head = Self::new(cfg, &mut w)?;
        w.finish()?;
        Ok(head)
    }

    /// Sets the threads of the GEMMs (`Par::Seq`, `Par::rayon(n)`; `rayon(0)` = all cores).
    pub fn with_parallelism(mut self, par: Par) -> Self {
        self.par = par;
        self
    }

    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// Channels C of Fc and Fs.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Once per sketch: `W' = W₁·diag(Fs) + W₂`, folded into the RPN conv taps and the ROI reduction.
    pub fn fold_query(&self, fs: &[f32]) -> Result<FoldedQuery, DetectorError> {
        let c = self.channels;
        if fs.len() != c {
            return Err(DetectorError::SketchFeatureLength {
                expected: c,
                got: fs.len(),
            });
        }
        let fused = fuse_weights(&self.fusion, fs);
        let taps: Vec<Vec<f32>> = self
            .rpn_taps
            .iter()
            .map(|t| fold_into(t, &fused, c, self.par))
            .collect();
        Ok(FoldedQuery {
            channels: c,
            rpn_conv: rpn_conv(&taps, c, self.cfg.rpn.mid_channels, &self.rpn_conv_b)?,
            roi: match &self.roi {
                RoiWeights::Light { reduce_w, .. } => {
                    RoiFold::Light(fold_into(reduce_w, &fused, c, self.par))
                }
                RoiWeights::Layer4(l4) => RoiFold::Layer4(Box::new(l4.fold(&fused, self.par)?)),
            },
        })
    }

    /// Checks Fc and the query; returns the feature map's `(h, w)`.
    pub fn check_inputs(
        &self,
        fc: &TensorView<'_>,
        q: &FoldedQuery,
    ) -> Result<(usize, usize), DetectorError> {
        let s = fc.shape();
        if s.n != 1 || s.c != self.channels || s.h == 0 || s.w == 0 {
            return Err(DetectorError::ImageFeatureShape {
                channels: self.channels,
                got: s.to_string(),
            });
        }
        if q.channels != self.channels {
            return Err(DetectorError::QueryMismatch {
                query: q.channels,
                model: self.channels,
            });
        }
        Ok((s.h, s.w))
    }

    /// RPN conv (3×3 + ReLU) and its two 1×1 heads.
    pub fn rpn_forward(
        &self,
        fc: TensorView<'_>,
        q: &FoldedQuery,
    ) -> Result<RpnMaps, DetectorError> {
        let (h, w) = self.check_inputs(&fc, q)?;
        let (m, a) = (self.cfg.rpn.mid_channels, self.cfg.rpn.num_anchors());
        let mut mid = Tensor::zeros(Nhwc::new(1, h, w, m));
        q.rpn_conv
            .forward(fc, mid.view_mut(), Epilogue::RELU, self.par)?;
        let mid = mid.into_vec();
        let both = linear(
            &mid,
            h * w,
            &self.rpn_out_w,
            &self.rpn_out_b,
            false,
            self.par,
        );
        let mut objectness = Vec::with_capacity(h * w * a);
        let mut deltas = Vec::with_capacity(h * w * 4 * a);
        for row in both.chunks_exact(5 * a) {
            objectness.extend_from_slice(&row[..a]);
            deltas.extend_from_slice(&row[a..]);
        }
        Ok(RpnMaps {
            h,
            w,
            objectness,
            deltas,
        })
    }

    /// Anchors → proposals: top `pre_nms_top_n` logits, decode, clip, size filter, NMS, top `post_nms_top_n`.
    pub fn proposals(&self, maps: &RpnMaps) -> Proposals {
        let rpn = &self.cfg.rpn;
        let stride = self.cfg.trunk.stride();
        let (iw, ih) = ((maps.w * stride) as f32, (maps.h * stride) as f32);
        let anchors = grid_anchors(rpn, maps.w, maps.h, stride);
        let logits = &maps.objectness;
        let mut order: Vec<usize> = (0..anchors.len()).collect();
        // Best logit first, ties by index: a total order, so the selection is deterministic.
        let cmp = |a: &usize, b: &usize| logits[*b].total_cmp(&logits[*a]).then(a.cmp(b));
        let n = rpn.pre_nms_top_n.min(order.len());
        if n < order.len() && n > 0 {
            order.select_nth_unstable_by(n - 1, cmp);
        }
        order.truncate(n);
        order.sort_unstable_by(cmp);
        let mut boxes = Vec::with_capacity(n);
        let mut scores = Vec::with_capacity(n);
        for &i in &order {
            let d = &maps.deltas[4 * i..4 * i + 4];
            let b = decode(&anchors[i], [d[0], d[1], d[2], d[3]], rpn.box_weights).clip(iw, ih);
            if !b.is_finite() || b.width() < rpn.min_size || b.height() < rpn.min_size {
                continue;
            }
            boxes.push(b);
            scores.push(1.0 / (1.0 + (-logits[i]).exp()));
        }
        let keep = nms(&boxes, &scores, rpn.nms_threshold, rpn.post_nms_top_n);
        Proposals {
            boxes: keep.iter().map(|&i| boxes[i]).collect(),
            scores: keep.iter().map(|&i| scores[i]).collect(),
        }
    }

    fn light_only(&self) -> DetectorError {
        DetectorError::Unsupported {
            what: "this stage with roi_head.kind = layer4".into(),
            why: "the reduce/align split belongs to the light head; use roi_features".into(),
        }
    }

    /// Light head: the folded 1×1 reduction on Fc, without its bias (added after ROI Align): `h·w × R`.
    pub fn roi_reduce(
        &self,
        fc: TensorView<'_>,
        q: &FoldedQuery,
    ) -> Result<Vec<f32>, DetectorError> {
        let (h, w) = self.check_inputs(&fc, q)?;
        let RoiFold::Light(reduce) = &q.roi else {
            return Err(self.light_only());
        };
        let rc = self.cfg.roi_head.reduce_channels;
        let mut out = vec![0.0; h * w * rc];
        matmul_nt(
            &mut out,
            fc.data(),
            reduce,
            h * w,
            self.channels,
            rc,
            false,
            self.par,
        );
        Ok(out)
    }

    fn align_params(&self) -> RoiAlignParams {
        let r = &self.cfg.roi_head;
        RoiAlignParams::new(
            1.0 / self.cfg.trunk.stride() as f32,
            r.pool_size,
            r.sampling_ratio,
        )
    }

    /// Light head: ROI Align on the reduced map, then the reduction's bias and ReLU:
    /// `n × P·P·R` (NHWC per ROI).
    pub fn roi_align(
        &self,
        reduced: &[f32],
        h: usize,
        w: usize,
        boxes: &[BoxXyxy],
    ) -> Result<Vec<f32>, DetectorError> {
        let RoiWeights::Light { reduce_b, .. } = &self.roi else {
            return Err(self.light_only());
        };
        let rc = self.cfg.roi_head.reduce_channels;
        if reduced.len() != h * w * rc {
            return Err(DetectorError::ImageFeatureShape {
                channels: rc,
                got: format!("{} values for a {h}×{w} map", reduced.len()),
            });
        }
        let mut feats = roi_align(reduced, h, w, rc, boxes, self.align_params(), self.par);
        bias_act(&mut feats, reduce_b, true);
        Ok(feats)
    }

    /// The per-ROI features the predictor reads: light head `n × P·P·R` (reduce, align, ReLU);
    /// layer4 head `n × out_channels` (align on Fc, layer4 with W' folded, mean pool).
    pub fn roi_features(
        &self,
        fc: TensorView<'_>,
        q: &FoldedQuery,
        boxes: &[BoxXyxy],
    ) -> Result<Vec<f32>, DetectorError> {
        let (h, w) = self.check_inputs(&fc, q)?;
        match (&self.roi, &q.roi) {
            (RoiWeights::Light { .. }, RoiFold::Light(_)) => {
                let reduced = self.roi_reduce(fc, q)?;
                self.roi_align(&reduced, h, w, boxes)
            }
            (RoiWeights::Layer4(l4), RoiFold::Layer4(f4)) => {
                let p = self.cfg.roi_head.pool_size;
                let c = self.channels;
                let aligned = roi_align(fc.data(), h, w, c, boxes, self.align_params(), self.par);
                let rois = TensorView::new(&aligned, layer4::roi_shape(boxes.len(), p, c))?;
                l4.forward(f4, rois, self.par)
            }
            _ => Err(DetectorError::QueryMismatch {
                query: q.channels,
                model: self.channels,
            }),
        }
    }

    /// Light head: fc6, fc7 (each + ReLU), then the class logits and class-specific deltas; layer4
    /// head: those two layers directly on the pooled features. `n` ROIs.
    pub fn roi_predict(&self, features: &[f32], n: usize) -> RoiOutput {
        let k = self.cfg.roi_head.num_classes;
        let both = match &self.roi {
            RoiWeights::Light {
                fc6_w,
                fc6_b,
                fc7_w,
                fc7_b,
                ..
            } => {
                let x = linear(features, n, fc6_w, fc6_b, true, self.par);
                let x = linear(&x, n, fc7_w, fc7_b, true, self.par);
                linear(&x, n, &self.pred_w, &self.pred_b, false, self.par)
            }
            RoiWeights::Layer4(_) => {
                linear(features, n, &self.pred_w, &self.pred_b, false, self.par)
            }
        };
        let mut class_logits = Vec::with_capacity(n * k);
        let mut box_deltas = Vec::with_capacity(n * 4 * k);
        for row in both.chunks_exact(5 * k) {
            class_logits.extend_from_slice(&row[..k]);
            box_deltas.extend_from_slice(&row[k..]);
        }
        RoiOutput {
            class_logits,
            box_deltas,
        }
    }

    /// Ranked grasps from the proposals and ROI outputs on an `h × w` feature map.
    pub fn decode(
        &self,
        proposals: &Proposals,
        roi: &RoiOutput,
        h: usize,
        w: usize,
        top_k: usize,
    ) -> Vec<Grasp> {
        let s = self.cfg.trunk.stride() as f32;
        crate::decode::decode_grasps(
            &self.cfg.roi_head,
            &proposals.boxes,
            &roi.class_logits,
            &roi.box_deltas,
            w as f32 * s,
            h as f32 * s,
            top_k,
        )
    }

    /// All stages, keeping every intermediate.
    pub fn detect_staged(
        &self,
        fc: TensorView<'_>,
        q: &FoldedQuery,
        top_k: usize,
    ) -> Result<Detection, DetectorError> {
        let rpn = self.rpn_forward(fc, q)?;
        let proposals = self.proposals(&rpn);
        let feats = self.roi_features(fc, q, &proposals.boxes)?;
        let roi = self.roi_predict(&feats, proposals.boxes.len());
        let grasps = self.decode(&proposals, &roi, rpn.h, rpn.w, top_k);
        Ok(Detection {
            rpn,
            proposals,
            roi,
            grasps,
        })
    }

    /// Fc and a folded query → the top-k grasps in image pixels, best first.
    pub fn detect(
        &self,
        fc: TensorView<'_>,
        q: &FoldedQuery,
        top_k: usize,
    ) -> Result<Vec<Grasp>, DetectorError> {
        Ok(self.detect_staged(fc, q, top_k)?.grasps)
    }
}
