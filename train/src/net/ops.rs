//! Tensor operations built from candle ops whose gradients are exact and fast on CPU (see the
//! module docs of [`super`]): the im2col convolution, the stem's max pool, a differentiable softmax.

use crate::error::{Result, TrainError};
use candle_core::{IndexOp, Tensor, D};

/// Convolution of an NCHW batch as im2col + one GEMM, built from ops (pad, gather, reshape,
/// matmul) whose gradients are exact in candle. candle 0.11's own conv2d backward is both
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
    if n == 0 || ci != c || !(stride == 1 || stride == 2) || dilation == 0 {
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
    // Columns [kh·kw·C, N·ho·wo]: the whole batch in one GEMM (a batch of sketch rasters).
    let cols = xp
        .reshape((n, c, hp * wp))?
        .index_select(&idx, 2)?
        .reshape((n, c, kh * kw, ho * wo))?
        .permute((2, 1, 0, 3))?
        .contiguous()?
        .reshape((kh * kw * c, n * ho * wo))?;
    // Kernel [O, C, kh, kw] → [O, kh·kw·C], matching the (ky, kx, c) order of `cols`.
    let wm = w
        .permute((0, 2, 3, 1))?
        .contiguous()?
        .reshape((o, kh * kw * c))?;
    let y = wm.matmul(&cols)?.reshape((o, n, ho, wo))?;
    Ok(if n == 1 {
        y.reshape((1, o, ho, wo))?
    } else {
        y.transpose(0, 1)?.contiguous()?
    })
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
    use candle_core::{Device, Var};

    #[test]
    fn gemm_conv_matches_candle_conv() {
        let dev = Device::Cpu;
        // Odd sizes and mixed parity on purpose: candle's forward is the reference here.
        for (n, h, w, k, stride, pad, dil) in [
            (1, 7, 10, 3, 1, 1, 1),
            (1, 9, 6, 3, 2, 1, 1),
            (1, 12, 17, 7, 2, 3, 1),
            (1, 5, 8, 1, 2, 0, 1),
            (1, 6, 6, 1, 1, 0, 1),
            (1, 8, 11, 3, 1, 2, 2),
            (1, 9, 7, 3, 2, 2, 2),
            // A batch: each image convolved on its own, in batch order.
            (3, 8, 6, 7, 2, 3, 1),
            (2, 9, 7, 3, 2, 2, 2),
        ] {
            let x = Tensor::randn(0f32, 1.0, (n, 3, h, w), &dev).unwrap();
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
            assert!(d < 1e-4, "{n}x{h}x{w} k{k:?} s{stride} d{dil}: {d}");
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
