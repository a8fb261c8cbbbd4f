//! The shipped model's first head layer (300 proposals × 6272 inputs × 512 outputs) on two
//! threads: `matmul_nt`, which splits the output columns across the threads, against faer's own
//! parallel GEMM on the same operands (median of 9 after a warm-up):
//! `cargo run --release -p sketchgrasp-detector --example head_gemm`.

use faer::{Accum, MatMut, MatRef, Par};
use sketchgrasp_detector::linalg::matmul_nt;
use std::time::Instant;

fn median_ms(mut f: impl FnMut()) -> f64 {
    f();
    let mut ts: Vec<f64> = (0..9)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    ts[4]
}

fn main() {
    let (m, k, n) = (300, 6272, 512);
    let x: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.1).collect();
    let w: Vec<f32> = (0..n * k).map(|i| (i % 7) as f32 * 0.1).collect();
    let mut out = vec![0.0f32; m * n];
    let split = median_ms(|| matmul_nt(&mut out, &x, &w, m, k, n, false, Par::rayon(2)));
    let faer = median_ms(|| {
        let dst = MatMut::from_row_major_slice_mut(&mut out, m, n);
        let lhs = MatRef::from_row_major_slice(&x, m, k);
        let rhs = MatRef::from_row_major_slice(&w, n, k).transpose();
        faer::linalg::matmul::matmul(dst, Accum::Replace, lhs, rhs, 1.0f32, Par::rayon(2));
    });
    let gflops = |ms: f64| 2.0 * (m * k * n) as f64 / ms / 1e6;
    println!(
        "{m}×{k}×{n}, 2 threads: split by columns {split:.2} ms ({:.0} GFLOP/s), faer's own split {faer:.2} ms ({:.0} GFLOP/s)",
        gflops(split),
        gflops(faer)
    );
}
