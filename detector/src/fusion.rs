//! The fusion `F = W·[Fc ⊙ Fs ; Fc]` and its fold into the layers that consume F.
//!
//! With `W = [W₁ W₂]` (`C × 2C`, input channels `0..C` multiply `Fc ⊙ Fs`, `C..2C` multiply `Fc`),
//! per pixel `F = W₁·diag(Fs)·Fc + W₂·Fc = W'·Fc` with
//!
//! ```text
//! W'[o, i] = W[o, i]·Fs[i] + W[o, C + i]
//! ```
//!
//! computed once per sketch. F has no bias or activation, so any linear consumer `K` of F (each tap of
//! the RPN's 3×3 convolution; the ROI head's 1×1 reduction) satisfies `K·F = (K·W')·Fc`: the folded
//! weight `K·W'` reads Fc directly and F is never formed. The zero padding of the 3×3 convolution
//! stays exact because `W'·0 = 0`.

use crate::linalg::matmul_nn;
use faer::Par;

/// `W' = W₁·diag(Fs) + W₂` (`C × C`, row-major, out × in) from the fusion weight `C × 2C`.
pub fn fuse_weights(fusion: &[f32], fs: &[f32]) -> Vec<f32> {
    let c = fs.len();
    debug_assert_eq!(fusion.len(), 2 * c * c);
    let mut out = vec![0.0; c * c];
    for o in 0..c {
        let row = &fusion[o * 2 * c..(o + 1) * 2 * c];
        let (w1, w2) = row.split_at(c);
        for i in 0..c {
            out[o * c + i] = w1[i] * fs[i] + w2[i];
        }
    }
    out
}

/// `K·W'` for a consumer weight `K` (`n × C`): the consumer's weight on Fc.
pub fn fold_into(consumer: &[f32], fused: &[f32], c: usize, par: Par) -> Vec<f32> {
    let n = consumer.len() / c;
    matmul_nn(consumer, fused, n, c, c, par)
}

/// The literal fusion over an `rows × C` NHWC map, for tests: builds `[Fc ⊙ Fs ; Fc]` per pixel and
/// multiplies by `W` in f64.
pub fn fuse_reference(fc: &[f32], fs: &[f32], fusion: &[f32]) -> Vec<f32> {
    let c = fs.len();
    let rows = fc.len() / c;
    let mut out = vec![0.0; rows * c];
    let mut cat = vec![0.0f64; 2 * c];
    for p in 0..rows {
        let px = &fc[p * c..(p + 1) * c];
        for i in 0..c {
            cat[i] = px[i] as f64 * fs[i] as f64;
            cat[c + i] = px[i] as f64;
        }
        for o in 0..c {
            let w = &fusion[o * 2 * c..(o + 1) * 2 * c];
            out[p * c + o] = w.iter().zip(&cat).map(|(&a, &b)| a as f64 * b).sum::<f64>() as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::tests::{assert_close, random_vec};
    use crate::linalg::{matmul_nt, matmul_nt_reference};
    use rand::SeedableRng;

    #[test]
    fn folded_consumer_equals_consumer_of_literal_fusion() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for &(c, n, rows) in &[(1, 1, 1), (8, 5, 12), (17, 33, 20)] {
            let fusion = random_vec(&mut rng, c * 2 * c);
            let fs = random_vec(&mut rng, c);
            let fc = random_vec(&mut rng, rows * c);
            let consumer = random_vec(&mut rng, n * c);
            let f = fuse_reference(&fc, &fs, &fusion);
            let literal = matmul_nt_reference(&f, &consumer, rows, c, n);
            let folded_w = fold_into(&consumer, &fuse_weights(&fusion, &fs), c, Par::Seq);
            let mut folded = vec![0.0; rows * n];
            matmul_nt(&mut folded, &fc, &folded_w, rows, c, n, false, Par::Seq);
            assert_close(&folded, &literal, 1e-4, "fold");
        }
    }
}
