//! What the kernels' unit tests share: seeded inputs, the weights in the GEMM layout the fast
//! paths take, and the reference output with a residual and the ReLU.

use super::{conv2d_reference, Conv2d, Conv2dParams};
use crate::tensor::{Nhwc, Tensor};

/// Uniform values in [-1, 1) from a seeded LCG.
pub(crate) fn uniform(seed: u64) -> impl FnMut() -> f32 {
    let mut state = seed;
    move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

/// A random case of `p` on an `n × h × w` input: PyTorch-layout weights scaled by `weight_scale`,
/// the same weights in GEMM layout (`(ky·kw + kx)·C + c` rows × `O`, as [`Conv2d::new`] lays
/// them out), a bias, the input, a residual, and `relu(reference + residual)`.
pub(crate) struct Case {
    pub weight_kxo: Vec<f32>,
    pub bias: Vec<f32>,
    pub input: Tensor,
    pub output_shape: Nhwc,
    pub residual: Vec<f32>,
    pub want: Vec<f32>,
}

impl Case {
    pub(crate) fn new(
        p: &Conv2dParams,
        n: usize,
        h: usize,
        w: usize,
        weight_scale: f32,
        seed: u64,
    ) -> Self {
        let mut rand = uniform(seed);
        let oihw: Vec<f32> = (0..p.weight_len()).map(|_| rand() * weight_scale).collect();
        let bias: Vec<f32> = (0..p.out_channels).map(|_| rand()).collect();
        let is = Nhwc::new(n, h, w, p.in_channels);
        let input = Tensor::from_vec(is, (0..is.len()).map(|_| rand()).collect()).unwrap();
        let os = p.output_shape(is).unwrap();
        let residual: Vec<f32> = (0..os.len()).map(|_| rand()).collect();
        let mut reference = Tensor::zeros(os);
        conv2d_reference(input.view(), &oihw, Some(&bias), p, reference.view_mut()).unwrap();
        let want = reference
            .data()
            .iter()
            .zip(&residual)
            .map(|(y, r)| (y + r).max(0.0))
            .collect();
        let conv = Conv2d::new(*p, &oihw, Some(&bias), None).unwrap();
        Self {
            weight_kxo: conv.weight_kxo().to_vec(),
            bias,
            input,
            output_shape: os,
            residual,
            want,
        }
    }

    /// The largest absolute difference of `got` from the wanted output.
    pub(crate) fn max_abs_err(&self, got: &[f32]) -> f32 {
        got.iter()
            .zip(&self.want)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
    }
}
