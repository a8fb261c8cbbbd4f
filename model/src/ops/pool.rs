//! Pooling on NHWC tensors: k×k max pool (PyTorch semantics: padding never wins, floor mode) and
//! global max / mean pooling over all pixels of each image.

use super::{for_each_block, SyncPtr};
use crate::tensor::{Nhwc, ShapeError, Tensor, TensorView, TensorViewMut};
use faer::Par;

/// A square max pool; the trunk's is `Pool2dParams::new(3, 2, 1)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pool2dParams {
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl Pool2dParams {
    pub const fn new(kernel: usize, stride: usize, padding: usize) -> Self {
        Self {
            kernel,
            stride,
            padding,
        }
    }
    pub fn output_shape(&self, input: Nhwc) -> Result<Nhwc, ShapeError> {
        if self.kernel == 0 || self.stride == 0 || 2 * self.padding > self.kernel {
            return Err(ShapeError::Invalid {
                op: "max_pool2d",
                why: format!("kernel and stride must be positive and padding at most half the kernel ({self:?})"),
            });
        }
        let axis = |size: usize| {
            let padded = size + 2 * self.padding;
            if padded < self.kernel || size == 0 {
                Err(ShapeError::Invalid {
                    op: "max_pool2d",
                    why: format!("input {input} is smaller than the kernel {}", self.kernel),
                })
            } else {
                Ok((padded - self.kernel) / self.stride + 1)
            }
        };
        Ok(Nhwc::new(input.n, axis(input.h)?, axis(input.w)?, input.c))
    }
    fn check(&self, input: Nhwc, output: Nhwc) -> Result<(), ShapeError> {
        let want = self.output_shape(input)?;
        ShapeError::expect_eq("max_pool2d", "output shape", want, output)?;
        Ok(())
    }
    /// Input index range of output coordinate `o` along an axis of `size`.
    fn window(&self, o: usize, size: usize) -> (usize, usize) {
        let start = (o * self.stride) as isize - self.padding as isize;
        let lo = start.max(0) as usize;
        let hi = ((start + self.kernel as isize) as usize).min(size);
        (lo, hi)
    }
}

/// Max pool, fast path: whole channel vectors at a time, output rows in parallel.
pub fn max_pool2d(
    input: TensorView<'_>,
    mut output: TensorViewMut<'_>,
    params: Pool2dParams,
    par: Par,
) -> Result<(), ShapeError> {
    let (is, os) = (input.shape(), output.shape());
    params.check(is, os)?;
    let c = is.c;
    let row_len = os.w * c;
    let out = SyncPtr(output.data_mut().as_mut_ptr());
    let data = input.data();
    for_each_block(os.n * os.h, par, |r| {
        let (n, oy) = (r / os.h, r % os.h);
        // SAFETY: output row r (of N·H rows, each W·C long) belongs to this block alone.
        let dst = unsafe { out.slice(r * row_len, row_len) };
        let (y0, y1) = params.window(oy, is.h);
        for ox in 0..os.w {
            let (x0, x1) = params.window(ox, is.w);
            let d = &mut dst[ox * c..(ox + 1) * c];
            d.fill(f32::NEG_INFINITY);
            for iy in y0..y1 {
                for ix in x0..x1 {
                    let at = is.index(n, iy, ix, 0);
                    for (d, &s) in d.iter_mut().zip(&data[at..at + c]) {
                        *d = d.max(s);
                    }
                }
            }
        }
    });
    Ok(())
}

/// Max pool, reference: one output element at a time over the padded window.
pub fn max_pool2d_reference(
    input: TensorView<'_>,
    mut output: TensorViewMut<'_>,
    params: Pool2dParams,
) -> Result<(), ShapeError> {
    let (is, os) = (input.shape(), output.shape());
    params.check(is, os)?;
    let out = output.data_mut();
    for n in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                for c in 0..os.c {
                    let mut m = f32::NEG_INFINITY;
                    for ky in 0..params.kernel {
                        for kx in 0..params.kernel {
                            let iy = (oy * params.stride + ky) as isize - params.padding as isize;
                            let ix = (ox * params.stride + kx) as isize - params.padding as isize;
                            if iy >= 0 && ix >= 0 && (iy as usize) < is.h && (ix as usize) < is.w {
                                m = m.max(input.at(n, iy as usize, ix as usize, c));
                            }
                        }
                    }
                    out[os.index(n, oy, ox, c)] = m;
                }
            }
        }
    }
    Ok(())
}

fn check_global(input: Nhwc, op: &'static str) -> Result<(), ShapeError> {
    if input.h == 0 || input.w == 0 {
        return Err(ShapeError::Invalid {
            op,
            why: format!("input {input} has no pixels"),
        });
    }
    Ok(())
}

/// Max over all pixels of each image: `N×H×W×C → N×1×1×C`.
pub fn global_max_pool(input: TensorView<'_>) -> Result<Tensor, ShapeError> {
    let s = input.shape();
    check_global(s, "global_max_pool")?;
    let mut out = Tensor::zeros(Nhwc::new(s.n, 1, 1, s.c));
    let px = s.h * s.w * s.c;
    for (dst, img) in out
        .data_mut()
        .chunks_exact_mut(s.c)
        .zip(input.data().chunks_exact(px))
    {
        dst.fill(f32::NEG_INFINITY);
        for p in img.chunks_exact(s.c) {
            for (d, &v) in dst.iter_mut().zip(p) {
                *d = d.max(v);
            }
        }
    }
    Ok(out)
}

/// Mean over all pixels of each image: `N×H×W×C → N×1×1×C` (f32 accumulation per channel).
pub fn global_mean_pool(input: TensorView<'_>) -> Result<Tensor, ShapeError> {
    let s = input.shape();
    check_global(s, "global_mean_pool")?;
    let mut out = Tensor::zeros(Nhwc::new(s.n, 1, 1, s.c));
    let px = s.h * s.w * s.c;
    let inv = 1.0 / (s.h * s.w) as f32;
    for (dst, img) in out
        .data_mut()
        .chunks_exact_mut(s.c)
        .zip(input.data().chunks_exact(px))
    {
        for p in img.chunks_exact(s.c) {
            for (d, &v) in dst.iter_mut().zip(p) {
                *d += v;
            }
        }
        dst.iter_mut().for_each(|d| *d *= inv);
    }
    Ok(out)
}

/// Reference global max: per channel, a scan over the pixels.
pub fn global_max_pool_reference(input: TensorView<'_>) -> Result<Tensor, ShapeError> {
    global_pool_reference(input, "global_max_pool", f32::NEG_INFINITY, f32::max, |m| m)
}

/// Reference global mean: per channel, f64 sum over the pixels.
pub fn global_mean_pool_reference(input: TensorView<'_>) -> Result<Tensor, ShapeError> {
    let s = input.shape();
    global_pool_reference(
        input,
        "global_mean_pool",
        0.0f64,
        |acc, v| acc + v as f64,
        |acc| (acc / (s.h * s.w) as f64) as f32,
    )
}

/// The references' scan: per image and channel, `acc = step(acc, v)` from `init` over the pixels
/// in raster order, then `finish(acc)`.
fn global_pool_reference<A: Copy>(
    input: TensorView<'_>,
    op: &'static str,
    init: A,
    step: impl Fn(A, f32) -> A,
    finish: impl Fn(A) -> f32,
) -> Result<Tensor, ShapeError> {
    let s = input.shape();
    check_global(s, op)?;
    let mut out = Tensor::zeros(Nhwc::new(s.n, 1, 1, s.c));
    for n in 0..s.n {
        for c in 0..s.c {
            let mut acc = init;
            for y in 0..s.h {
                for x in 0..s.w {
                    acc = step(acc, input.at(n, y, x, c));
                }
            }
            out.data_mut()[n * s.c + c] = finish(acc);
        }
    }
    Ok(out)
}
