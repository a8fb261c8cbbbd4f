//! `sketchgrasp bench sketch`: encoding one sketch with the graph encoder, single thread, fast path
//! against the literal reference in the same run.

use anyhow::{ensure, Result};
use sketchgrasp_model::config::ModelConfig;
use sketchgrasp_sketch::gcn::Scratch;
use sketchgrasp_sketch::{preprocess, GraphSketchEncoder, PreprocessConfig, Sketch, Stroke};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Graph nodes N_s (the sketch is capped to exactly this many).
    #[arg(long, default_value_t = 256)]
    nodes: usize,
    /// Timed runs of the fast path (the median is reported).
    #[arg(long, default_value_t = 300)]
    iters: usize,
    /// Threads for the fast path's GEMMs (the goal is stated for 1).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Timed runs of the reference.
    #[arg(long, default_value_t = 5)]
    reference_iters: usize,
}

/// A scribble of 8 wavy strokes with far more corners than RDP removes, so the cap decides N.
fn bench_sketch() -> Sketch {
    let strokes = (0..8)
        .map(|s| {
            let points = (0..200)
                .map(|i| {
                    let t = i as f32 / 199.0;
                    let wave = if i % 2 == 0 { 6.0 } else { -6.0 };
                    [30.0 * s as f32 + 20.0 * (3.0 * t).sin() + wave, 255.0 * t]
                })
                .collect();
            Stroke::new(points)
        })
        .collect();
    Sketch::new(strokes)
}

/// This core's f32 FMA throughput in GFLOP/s and the vector width it was measured at: ten
/// independent FMA chains in registers (no memory traffic), 16 lanes wide with AVX-512 and 8 with
/// AVX2 + FMA, the ceiling any GEMM on one core can reach. `None` without AVX2 + FMA.
fn fma_peak_gflops() -> Option<(f64, &'static str)> {
    #[cfg(target_arch = "x86_64")]
    {
        let time = |kernel: &dyn Fn(usize) -> f32, lanes: usize| {
            const ROUNDS: usize = 200_000;
            let mut runs: Vec<f64> = (0..7)
                .map(|_| {
                    let t = Instant::now();
                    std::hint::black_box(kernel(ROUNDS));
                    t.elapsed().as_secs_f64()
                })
                .collect();
            runs.sort_by(f64::total_cmp);
            // 10 chains × lanes × 2 FLOP per FMA.
            (ROUNDS * 10 * lanes * 2) as f64 / runs[0] / 1e9
        };
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above).
            let kernel = |rounds| unsafe { fma_chains_avx512(rounds) };
            return Some((time(&kernel, 16), "AVX-512"));
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            let kernel = |rounds| unsafe { fma_chains_avx2(rounds) };
            return Some((time(&kernel, 8), "AVX2"));
        }
    }
    None
}

/// Ten FMA chains of one vector type; the accumulators are named (not an array) so they stay in
/// registers, and the inputs are opaque so the compiler cannot fold the chains.
#[cfg(target_arch = "x86_64")]
macro_rules! fma_chains {
    ($name:ident, $features:literal, $vec:ty, $set1:ident, $fmadd:ident, $add:ident, $store:ident, $lanes:literal) => {
        #[target_feature(enable = $features)]
        unsafe fn $name(rounds: usize) -> f32 {
            use std::arch::x86_64::*;
            let a: $vec = $set1(std::hint::black_box(0.999_9));
            let b: $vec = $set1(std::hint::black_box(1e-4));
            let x: $vec = $set1(std::hint::black_box(1.0));
            let (mut c0, mut c1, mut c2, mut c3, mut c4) = (x, x, x, x, x);
            let (mut c5, mut c6, mut c7, mut c8, mut c9) = (x, x, x, x, x);
            for _ in 0..std::hint::black_box(rounds) {
                c0 = $fmadd(c0, a, b);
                c1 = $fmadd(c1, a, b);
                c2 = $fmadd(c2, a, b);
                c3 = $fmadd(c3, a, b);
                c4 = $fmadd(c4, a, b);
                c5 = $fmadd(c5, a, b);
                c6 = $fmadd(c6, a, b);
                c7 = $fmadd(c7, a, b);
                c8 = $fmadd(c8, a, b);
                c9 = $fmadd(c9, a, b);
            }
            let sum = [c1, c2, c3, c4, c5, c6, c7, c8, c9]
                .into_iter()
                .fold(c0, |s, c| $add(s, c));
            let mut lanes = [0f32; $lanes];
            // SAFETY: `lanes` holds one vector's f32s, what an unaligned store writes.
            unsafe { $store(lanes.as_mut_ptr(), sum) };
            lanes.iter().sum()
        }
    };
}
#[cfg(target_arch = "x86_64")]
fma_chains!(
    fma_chains_avx2,
    "avx2,fma",
    __m256,
    _mm256_set1_ps,
    _mm256_fmadd_ps,
    _mm256_add_ps,
    _mm256_storeu_ps,
    8
);
#[cfg(target_arch = "x86_64")]
fma_chains!(
    fma_chains_avx512,
    "avx512f",
    __m512,
    _mm512_set1_ps,
    _mm512_fmadd_ps,
    _mm512_add_ps,
    _mm512_storeu_ps,
    16
);

fn median_ms(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2] * 1e3
}

pub fn run(args: Args) -> Result<()> {
    ensure!(
        args.iters > 0 && args.reference_iters > 0,
        "iteration counts must be positive"
    );
    let config = ModelConfig::paper();
    let prep = PreprocessConfig {
        max_nodes: args.nodes,
        ..PreprocessConfig::from(&config.sketch)
    };
    let graph = preprocess(&bench_sketch(), &prep)?;
    ensure!(
        graph.num_nodes() == args.nodes,
        "the bench sketch gave {} nodes, not {}",
        graph.num_nodes(),
        args.nodes
    );
    let channels = config.feature_channels();
    let enc = GraphSketchEncoder::random(&config.sketch, channels, 0).with_threads(args.threads);
    let mut scratch = Scratch::default();
    let mut out = vec![0.0; channels];
    for _ in 0..10 {
        enc.encode_into(&graph, &mut scratch, &mut out)?;
    }
    let fast: Vec<f64> = (0..args.iters)
        .map(|_| {
            let t = Instant::now();
            enc.encode_into(&graph, &mut scratch, &mut out)
                .expect("validated above");
            t.elapsed().as_secs_f64()
        })
        .collect();
    let mut reference_out = Vec::new();
    let reference: Vec<f64> = (0..args.reference_iters)
        .map(|_| {
            let t = Instant::now();
            reference_out = enc.encode_reference(&graph).expect("validated above");
            t.elapsed().as_secs_f64()
        })
        .collect();
    let max_diff = out
        .iter()
        .zip(&reference_out)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    let h = config.sketch.hidden;
    let n = graph.num_nodes();
    // Multiply-adds of the fast path: per EdgeConv one N × d × 2H GEMM, then N × 4H × C.
    let macs = n * (2 * 2 * h + 3 * h * 2 * h) + n * 4 * h * channels;
    let (fm, rm) = (median_ms(fast), median_ms(reference));
    println!(
        "graph sketch encoder, {n} nodes, {} directed edges, H = {h}, C = {channels}, {} thread(s)",
        graph.edges.len(),
        args.threads.max(1)
    );
    println!(
        "fast (split-weight GEMMs, faer): median {fm:.3} ms over {} runs ({:.1} GFLOP/s)",
        args.iters,
        2.0 * macs as f64 / (fm * 1e-3) / 1e9
    );
    println!(
        "reference (gather + naive GEMM): median {rm:.3} ms over {} runs",
        args.reference_iters
    );
    println!(
        "speed-up {:.1}×; max |fast − reference| = {max_diff:.2e}",
        rm / fm
    );
    // The roofline: the projection N × 4H × C is most of the work and cannot be skipped.
    let proj_flop = 2.0 * (n * 4 * h * channels) as f64;
    match fma_peak_gflops() {
        Some((peak, width)) => println!(
            "this core's f32 FMA peak {peak:.1} GFLOP/s ({width}, measured, registers only): fast path at \
             {:.0}% of it; the {:.0} MFLOP projection alone needs ≥ {:.2} ms at peak",
            100.0 * 2.0 * macs as f64 / (fm * 1e-3) / 1e9 / peak,
            proj_flop / 1e6,
            proj_flop / (peak * 1e9) * 1e3
        ),
        None => println!("f32 FMA peak: not measured (no AVX2 + FMA on this CPU)"),
    }
    if n == 256 && args.threads <= 1 {
        let verdict = if fm <= 2.0 { "met" } else { "not met" };
        println!("goal ≤ 2 ms for 256 nodes, 1 thread: {verdict}");
    }
    Ok(())
}
