//! Inference-mode batch norm: folded into a convolution's or linear layer's weights at load, or
//! applied with each image's own statistics after the convolution.

use super::conv::Epilogue;
use super::{for_each_block, SyncPtr};
use crate::tensor::{Nhwc, ShapeError, TensorViewMut};
use faer::Par;

/// Inference-mode batch norm: `y = (x − μ)/√(σ² + ε)·γ + β`.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNorm {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    pub eps: f32,
}

impl BatchNorm {
    /// Per-channel `(scale, shift)` with `y = x·scale + shift`.
    pub fn scale_shift(&self) -> (Vec<f32>, Vec<f32>) {
        let scale: Vec<f32> = (0..self.weight.len())
            .map(|c| {
                (self.weight[c] as f64 / (self.running_var[c] as f64 + self.eps as f64).sqrt())
                    as f32
            })
            .collect();
        let shift = (0..self.weight.len())
            .map(|c| self.bias[c] - self.running_mean[c] * scale[c])
            .collect();
        (scale, shift)
    }
    pub fn channels(&self) -> usize {
        self.weight.len()
    }
    pub(super) fn check(&self, channels: usize, op: &'static str) -> Result<(), ShapeError> {
        for (what, v) in [
            ("batch-norm weight length", &self.weight),
            ("batch-norm bias length", &self.bias),
            ("batch-norm running_mean length", &self.running_mean),
            ("batch-norm running_var length", &self.running_var),
        ] {
            ShapeError::expect_eq(op, what, channels, v.len())?;
        }
        Ok(())
    }
    /// Reference: applies the normalisation in place to an NHWC tensor.
    pub fn apply_reference(&self, mut t: TensorViewMut<'_>) -> Result<(), ShapeError> {
        self.check(t.shape().c, "batch_norm")?;
        let c = t.shape().c;
        for (i, v) in t.data_mut().iter_mut().enumerate() {
            let ch = i % c;
            let x = (*v as f64 - self.running_mean[ch] as f64)
                / (self.running_var[ch] as f64 + self.eps as f64).sqrt();
            *v = (x * self.weight[ch] as f64 + self.bias[ch] as f64) as f32;
        }
        Ok(())
    }
}

/// The bias of `n` outputs (zero where absent) with `bn` folded in, and the per-output scale the
/// weights take (one where there is no `bn`); `check_bn` vets `bn` first.
pub(super) fn fold_bias(
    op: &'static str,
    bias: Option<&[f32]>,
    n: usize,
    bn: Option<&BatchNorm>,
    check_bn: impl Fn(&BatchNorm) -> Result<(), ShapeError>,
) -> Result<(Vec<f32>, Vec<f32>), ShapeError> {
    let mut b = match bias {
        Some(b) => {
            ShapeError::expect_eq(op, "bias length", n, b.len())?;
            b.to_vec()
        }
        None => vec![0.0; n],
    };
    let mut scale = vec![1.0f32; n];
    if let Some(bn) = bn {
        check_bn(bn)?;
        let (s, shift) = bn.scale_shift();
        for o in 0..n {
            b[o] = b[o] * s[o] + shift[o];
        }
        scale = s;
    }
    Ok((b, scale))
}

impl BatchNorm {
    fn check_image_stats(&self, t: Nhwc, e: &Epilogue<'_>) -> Result<(), ShapeError> {
        self.check(t.c, "batch_norm (image statistics)")?;
        if let Some(r) = e.residual {
            ShapeError::expect_eq(
                "batch_norm (image statistics)",
                "residual shape",
                t,
                r.shape(),
            )?;
        }
        Ok(())
    }

    /// Normalises each sample of an NHWC tensor in place with its own per-channel mean and
    /// (biased) variance over its pixels, then `γ`, `β`; then the epilogue's residual and ReLU.
    /// The running statistics are not used.
    pub fn apply_image_stats(
        &self,
        mut t: TensorViewMut<'_>,
        epilogue: Epilogue<'_>,
        par: Par,
    ) -> Result<(), ShapeError> {
        let s = t.shape();
        self.check_image_stats(s, &epilogue)?;
        let per = s.h * s.w * s.c;
        if per == 0 {
            return Ok(());
        }
        // One image per task: each has its own statistics.
        let data = SyncPtr(t.data_mut().as_mut_ptr());
        for_each_block(s.n, par, |n| {
            // SAFETY: image n's values, disjoint from every other task's and inside the tensor.
            let x = unsafe { data.slice(n * per, per) };
            let residual = epilogue.residual.map(|r| &r.data()[n * per..(n + 1) * per]);
            self.normalise_image(x, s.c, residual, epilogue.relu);
        });
        Ok(())
    }

    /// One image's `x = act(BN_image(x) + residual)`, `c` channels a pixel.
    fn normalise_image(&self, x: &mut [f32], c: usize, residual: Option<&[f32]>, relu: bool) {
        let pixels = (x.len() / c) as f64;
        let mut mean = vec![0.0f64; c];
        for px in x.chunks_exact(c) {
            for (m, &v) in mean.iter_mut().zip(px) {
                *m += v as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= pixels);
        let mut var = vec![0.0f64; c];
        for px in x.chunks_exact(c) {
            for ((s2, &v), &m) in var.iter_mut().zip(px).zip(&mean) {
                let d = v as f64 - m;
                *s2 += d * d;
            }
        }
        let mut scale = vec![0.0f32; c];
        let mut shift = vec![0.0f32; c];
        for ch in 0..c {
            let sc = self.weight[ch] as f64 / (var[ch] / pixels + self.eps as f64).sqrt();
            scale[ch] = sc as f32;
            shift[ch] = (self.bias[ch] as f64 - mean[ch] * sc) as f32;
        }
        for (i, px) in x.chunks_exact_mut(c).enumerate() {
            for (ch, v) in px.iter_mut().enumerate() {
                let mut y = *v * scale[ch] + shift[ch];
                if let Some(r) = residual {
                    y += r[i * c + ch];
                }
                *v = if relu { y.max(0.0) } else { y };
            }
        }
    }

    /// Reference for [`BatchNorm::apply_image_stats`]: each sample and channel on its own, in f64.
    /// Deliberately independent of the fast path (only the shape check is shared): the tests
    /// compare the two.
    pub fn apply_image_stats_reference(
        &self,
        mut t: TensorViewMut<'_>,
        epilogue: Epilogue<'_>,
    ) -> Result<(), ShapeError> {
        let s = t.shape();
        self.check_image_stats(s, &epilogue)?;
        let at = |n: usize, y: usize, x: usize, ch: usize| ((n * s.h + y) * s.w + x) * s.c + ch;
        let data = t.data_mut();
        for n in 0..s.n {
            for ch in 0..s.c {
                let idx: Vec<usize> = (0..s.h)
                    .flat_map(|y| (0..s.w).map(move |x| (y, x)))
                    .map(|(y, x)| at(n, y, x, ch))
                    .collect();
                let count = idx.len() as f64;
                let mean = idx.iter().map(|&i| data[i] as f64).sum::<f64>() / count;
                let var = idx
                    .iter()
                    .map(|&i| (data[i] as f64 - mean).powi(2))
                    .sum::<f64>()
                    / count;
                for &i in &idx {
                    let mut y = (data[i] as f64 - mean) / (var + self.eps as f64).sqrt()
                        * self.weight[ch] as f64
                        + self.bias[ch] as f64;
                    if let Some(r) = epilogue.residual {
                        y += r.data()[i] as f64;
                    }
                    if epilogue.relu {
                        y = y.max(0.0);
                    }
                    data[i] = y as f32;
                }
            }
        }
        Ok(())
    }
}
