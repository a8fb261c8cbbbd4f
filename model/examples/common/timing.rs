//! Timing shared by the examples: one warm-up, then the median of 7 runs.

use sketchgrasp_model::ops::{par_threads, Conv2d, Epilogue};
use sketchgrasp_model::Tensor;
use std::time::Instant;

/// The median wall time of `conv` on `x`, in ms.
pub fn median_ms(
    conv: &Conv2d,
    x: &Tensor,
    out: &mut Tensor,
    epi: Epilogue<'_>,
    threads: usize,
) -> f64 {
    let par = par_threads(threads);
    conv.forward(x.view(), out.view_mut(), epi, par)
        .expect("shapes match");
    let mut ts: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            conv.forward(x.view(), out.view_mut(), epi, par)
                .expect("shapes match");
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    ts[3]
}
