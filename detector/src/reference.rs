//! The head computed literally, straight from the PyTorch-layout tensors: F = W·[Fc ⊙ Fs ; Fc] formed
//! per pixel, the 3×3 convolution on F, ROI Align on F, the 1×1 reduction per bin, the fc layers on
//! PyTorch's flattening. Slow; it is the ground truth the folded fast path is tested against.

use crate::boxes::BoxXyxy;
use crate::fusion::fuse_reference;
use crate::head::{RoiOutput, RpnMaps};
use crate::linalg::{conv3x3_reference, matmul_nt_reference};
use crate::roi_align::{roi_align_reference, RoiAlignParams};
use sketchgrasp_model::config::ModelConfig;
use sketchgrasp_model::NamedTensor;

fn get<'a>(tensors: &'a [NamedTensor], name: &str) -> &'a [f32] {
    &tensors
        .iter()
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("reference head: tensor {name} missing"))
        .data
}

/// The linear layer `layer` (its `.weight` and `.bias`) on `m` rows of `x`, then ReLU if asked.
fn linear_ref(tensors: &[NamedTensor], layer: &str, x: &[f32], m: usize, relu: bool) -> Vec<f32> {
    let w = get(tensors, &format!("{layer}.weight"));
    let b = get(tensors, &format!("{layer}.bias"));
    let n = b.len();
    let mut y = matmul_nt_reference(x, w, m, w.len() / n, n);
    for row in y.chunks_exact_mut(n) {
        for (v, bb) in row.iter_mut().zip(b) {
            *v += bb;
            if relu {
                *v = v.max(0.0);
            }
        }
    }
    y
}

/// The literal fused map F (`h·w × C`).
pub fn fused_map(tensors: &[NamedTensor], fc: &[f32], fs: &[f32]) -> Vec<f32> {
    fuse_reference(fc, fs, get(tensors, "fusion.weight"))
}

/// The RPN on the literal F.
pub fn rpn_forward(
    cfg: &ModelConfig,
    tensors: &[NamedTensor],
    f: &[f32],
    h: usize,
    w: usize,
) -> RpnMaps {
    let (c, m, a) = (
        cfg.feature_channels(),
        cfg.rpn.mid_channels,
        cfg.rpn.num_anchors(),
    );
    let mut mid = conv3x3_reference(f, h, w, c, get(tensors, "rpn.conv.weight"), m);
    let b = get(tensors, "rpn.conv.bias");
    for row in mid.chunks_exact_mut(m) {
        for (v, bb) in row.iter_mut().zip(b) {
            *v = (*v + bb).max(0.0);
        }
    }
    let objectness = linear_ref(tensors, "rpn.cls_logits", &mid, h * w, false);
    let deltas = linear_ref(tensors, "rpn.bbox_pred", &mid, h * w, false);
    debug_assert_eq!(objectness.len(), h * w * a);
    RpnMaps {
        h,
        w,
        objectness,
        deltas,
    }
}

/// ROI Align (reference) of every box over the literal F (`h × w × C`), at the trunk's stride.
fn align_ref(cfg: &ModelConfig, f: &[f32], h: usize, w: usize, boxes: &[BoxXyxy]) -> Vec<f32> {
    let r = &cfg.roi_head;
    let scale = 1.0 / cfg.trunk.stride() as f32;
    roi_align_reference(
        f,
        h,
        w,
        cfg.feature_channels(),
        boxes,
        RoiAlignParams::new(scale, r.pool_size, r.sampling_ratio),
    )
}

/// The light ROI head on the literal F: ROI Align (C channels) → reduce + ReLU per bin → flatten
/// `(c·P + y)·P + x` → fc6 + ReLU → fc7 + ReLU → class logits, deltas.
pub fn roi_head(
    cfg: &ModelConfig,
    tensors: &[NamedTensor],
    f: &[f32],
    h: usize,
    w: usize,
    boxes: &[BoxXyxy],
) -> RoiOutput {
    let r = &cfg.roi_head;
    let (rc, p) = (r.reduce_channels, r.pool_size);
    let n = boxes.len();
    let aligned = align_ref(cfg, f, h, w, boxes);
    let reduced = linear_ref(tensors, "roi_head.reduce", &aligned, n * p * p, true);
    let mut flat = vec![0.0; n * rc * p * p];
    for i in 0..n {
        for y in 0..p {
            for x in 0..p {
                for ch in 0..rc {
                    flat[i * rc * p * p + (ch * p + y) * p + x] =
                        reduced[((i * p + y) * p + x) * rc + ch];
                }
            }
        }
    }
    let x = linear_ref(tensors, "roi_head.fc6", &flat, n, true);
    let x = linear_ref(tensors, "roi_head.fc7", &x, n, true);
    RoiOutput {
        class_logits: linear_ref(tensors, "roi_head.cls_score", &x, n, false),
        box_deltas: linear_ref(tensors, "roi_head.bbox_pred", &x, n, false),
    }
}

fn conv_bn_reference(
    tensors: &[NamedTensor],
    spec: &crate::layer4::ConvSpec,
    x: &sketchgrasp_model::Tensor,
) -> sketchgrasp_model::Tensor {
    use sketchgrasp_model::ops::{conv2d_reference, BatchNorm};
    let os = spec
        .params
        .output_shape(x.shape())
        .expect("reference layer4: geometry");
    let mut y = sketchgrasp_model::Tensor::zeros(os);
    let w = get(tensors, &format!("{}.weight", spec.conv));
    conv2d_reference(x.view(), w, None, &spec.params, y.view_mut()).expect("reference conv");
    let bn = |f: &str| get(tensors, &format!("{}.{f}", spec.bn)).to_vec();
    BatchNorm {
        weight: bn("weight"),
        bias: bn("bias"),
        running_mean: bn("running_mean"),
        running_var: bn("running_var"),
        eps: 1e-5,
    }
    .apply_reference(y.view_mut())
    .expect("reference bn");
    y
}

/// The layer4 ROI head on the literal F: ROI Align (C channels) → torchvision layer4 (conv, BN,
/// ReLU, shortcut, unfolded) → mean pool → class logits, deltas.
pub fn roi_head_layer4(
    cfg: &ModelConfig,
    tensors: &[NamedTensor],
    f: &[f32],
    h: usize,
    w: usize,
    boxes: &[BoxXyxy],
) -> RoiOutput {
    use sketchgrasp_model::{Nhwc, Tensor};
    let c = cfg.feature_channels();
    let p = cfg.roi_head.pool_size;
    let n = boxes.len();
    let aligned = align_ref(cfg, f, h, w, boxes);
    let mut x = Tensor::from_vec(Nhwc::new(n, p, p, c), aligned).expect("aligned shape");
    let relu = |t: &mut Tensor| t.data_mut().iter_mut().for_each(|v| *v = v.max(0.0));
    for block in crate::layer4::layout(cfg) {
        let (main, down): (Vec<_>, Vec<_>) =
            block.iter().partition(|s| !s.conv.contains("downsample"));
        let shortcut = match down.first() {
            Some(d) => conv_bn_reference(tensors, d, &x),
            None => x.clone(),
        };
        let mut y = x.clone();
        for (i, s) in main.iter().enumerate() {
            y = conv_bn_reference(tensors, s, &y);
            if i + 1 < main.len() {
                relu(&mut y);
            }
        }
        for (a, b) in y.data_mut().iter_mut().zip(shortcut.data()) {
            *a += b;
        }
        relu(&mut y);
        x = y;
    }
    let s = x.shape();
    let mut pooled = vec![0.0f32; n * s.c];
    for i in 0..n {
        for ch in 0..s.c {
            let mut acc = 0.0f64;
            for px in 0..s.h * s.w {
                acc += x.data()[(i * s.h * s.w + px) * s.c + ch] as f64;
            }
            pooled[i * s.c + ch] = (acc / (s.h * s.w) as f64) as f32;
        }
    }
    RoiOutput {
        class_logits: linear_ref(tensors, "roi_head.cls_score", &pooled, n, false),
        box_deltas: linear_ref(tensors, "roi_head.bbox_pred", &pooled, n, false),
    }
}
