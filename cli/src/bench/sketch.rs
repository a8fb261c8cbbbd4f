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
    if n == 256 && args.threads <= 1 {
        let verdict = if fm <= 2.0 { "met" } else { "not met" };
        println!("goal ≤ 2 ms for 256 nodes, 1 thread: {verdict}");
    }
    Ok(())
}
