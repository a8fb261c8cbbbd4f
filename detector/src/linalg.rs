//! The few dense kernels the head needs, on faer GEMM, each beside its naive reference.
//!
//! Matrices are row-major `&[f32]`. Weights keep PyTorch's `out × in` layout, so a linear layer is
//! `Y = X · Wᵀ` and faer reads `Wᵀ` as a transposed view without copying.

use faer::{Accum, MatMut, MatRef, Par};

/// `out (m×n) (+)= x (m×k) · wᵀ` with `w` stored `n × k`.
#[allow(clippy::too_many_arguments)]
pub fn matmul_nt(
    out: &mut [f32],
    x: &[f32],
    w: &[f32],
    m: usize,
    k: usize,
    n: usize,
    acc: bool,
    par: Par,
) {
    debug_assert_eq!(out.len(), m * n);
    debug_assert!(x.len() >= m * k && w.len() == n * k);
    if m == 0 || n == 0 {
        return;
    }
    let dst = MatMut::from_row_major_slice_mut(out, m, n);
    let lhs = MatRef::from_row_major_slice(&x[..m * k], m, k);
    let rhs = MatRef::from_row_major_slice(w, n, k).transpose();
    let beta = if acc { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(dst, beta, lhs, rhs, 1.0f32, par);
}

/// `a (m×k) · b (k×n)`, both row-major.
pub fn matmul_nn(a: &[f32], b: &[f32], m: usize, k: usize, n: usize, par: Par) -> Vec<f32> {
    let mut out = vec![0.0; m * n];
    if m * n == 0 {
        return out;
    }
    let dst = MatMut::from_row_major_slice_mut(&mut out, m, n);
    let lhs = MatRef::from_row_major_slice(a, m, k);
    let rhs = MatRef::from_row_major_slice(b, k, n);
    faer::linalg::matmul::matmul(dst, Accum::Replace, lhs, rhs, 1.0f32, par);
    out
}

/// Naive `x · wᵀ` (f64 accumulation), the reference for [`matmul_nt`].
pub fn matmul_nt_reference(x: &[f32], w: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    let mut out = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0f64;
            for l in 0..k {
                s += x[i * k + l] as f64 * w[j * k + l] as f64;
            }
            out[i * n + j] = s as f32;
        }
    }
    out
}

/// A fully connected layer `y = x·Wᵀ + b`, optionally followed by ReLU; `x` has `m` rows.
pub fn linear(x: &[f32], m: usize, w: &[f32], b: &[f32], relu: bool, par: Par) -> Vec<f32> {
    let n = b.len();
    let k = w.len() / n.max(1);
    let mut out = vec![0.0; m * n];
    matmul_nt(&mut out, x, w, m, k, n, false, par);
    bias_act(&mut out, b, relu);
    out
}

/// Adds `b` to every row and applies ReLU when asked.
pub fn bias_act(rows: &mut [f32], b: &[f32], relu: bool) {
    if b.is_empty() {
        return;
    }
    for row in rows.chunks_exact_mut(b.len()) {
        for (v, &bb) in row.iter_mut().zip(b) {
            let s = *v + bb;
            *v = if relu { s.max(0.0) } else { s };
        }
    }
}

/// Literal 3×3 zero-padded convolution with an OIHW weight `[m, c, 3, 3]`, for tests.
pub fn conv3x3_reference(
    input: &[f32],
    h: usize,
    w: usize,
    c: usize,
    weight: &[f32],
    m: usize,
) -> Vec<f32> {
    let mut out = vec![0.0; h * w * m];
    for y in 0..h {
        for x in 0..w {
            for o in 0..m {
                let mut s = 0.0f64;
                for ky in 0..3 {
                    for kx in 0..3 {
                        let (iy, ix) = (y as isize + ky as isize - 1, x as isize + kx as isize - 1);
                        if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                            continue;
                        }
                        let base = (iy as usize * w + ix as usize) * c;
                        for i in 0..c {
                            s += input[base + i] as f64
                                * weight[((o * c + i) * 3 + ky) * 3 + kx] as f64;
                        }
                    }
                }
                out[(y * w + x) * m + o] = s as f32;
            }
        }
    }
    out
}

/// Splits an OIHW `[m, c, 3, 3]` weight into nine `m × c` tap matrices (`t = ky·3 + kx`).
pub fn split_taps(weight: &[f32], m: usize, c: usize) -> Vec<Vec<f32>> {
    (0..9)
        .map(|t| {
            let mut tap = vec![0.0; m * c];
            for o in 0..m {
                for i in 0..c {
                    tap[o * c + i] = weight[(o * c + i) * 9 + t];
                }
            }
            tap
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    pub(crate) fn random_vec(rng: &mut impl Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    pub(crate) fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * (1.0 + y.abs()),
                "{what}: element {i}: {x} vs {y}"
            );
        }
    }

    #[test]
    fn matmul_matches_reference_across_tile_edges() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for &(m, k, n) in &[
            (1, 1, 1),
            (15, 16, 17),
            (17, 33, 15),
            (64, 129, 31),
            (3, 0, 4),
            (7, 40, 100), // threads split the 100 columns
            (9, 20, 257),
        ] {
            let x = random_vec(&mut rng, m * k);
            let w = random_vec(&mut rng, n * k);
            for par in [Par::Seq, Par::rayon(2), Par::rayon(3)] {
                let mut out = vec![1.0; m * n];
                matmul_nt(&mut out, &x, &w, m, k, n, false, par);
                let want = matmul_nt_reference(&x, &w, m, k, n);
                assert_close(&out, &want, 1e-4, "matmul_nt");
                matmul_nt(&mut out, &x, &w, m, k, n, true, par);
                let twice: Vec<f32> = want.iter().map(|v| 2.0 * v).collect();
                assert_close(&out, &twice, 1e-4, "matmul_nt, accumulated");
            }
            let want = matmul_nt_reference(&x, &w, m, k, n);
            // matmul_nn(a, b) with b = wᵀ.
            let mut wt = vec![0.0; k * n];
            for j in 0..n {
                for l in 0..k {
                    wt[l * n + j] = w[j * k + l];
                }
            }
            assert_close(
                &matmul_nn(&x, &wt, m, k, n, Par::Seq),
                &want,
                1e-4,
                "matmul_nn",
            );
        }
    }
}
