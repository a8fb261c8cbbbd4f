//! `sketchgrasp bench pipeline`: the real process graph (the demo's, through `demo::run_graph`)
//! at a chosen resolution; end-to-end and per-stage latency from the header stamps (HDR
//! histograms, `demo::latency_table`); `--trace` writes the run's timeline. Stages are each service's received → published; end to
//! end is the camera's publish to the executor's publish.

use crate::demo;
use anyhow::{ensure, Context, Result};
use sketchgrasp_profile::latency;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Frame height in pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Frame width in pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Frames to run (the graph is lock-step: one frame in flight).
    #[arg(long, default_value_t = 20)]
    frames: u64,
    /// Frames run first and left out of the table: the first frame pays for first-touch page
    /// faults and buffers each stage allocates once, and was the p99 frame of most short runs.
    #[arg(long, default_value_t = 2)]
    warmup: u64,
    /// Write {"width", "height", "frames", "warmup", "latency_ms": {STAGE: {"p50", "p90", "p99",
    /// "max"}, "end_to_end": {...}}, "hops_ms": {SERVICE: {...}}} here.
    #[arg(long, value_name = "OUT")]
    json: Option<PathBuf>,
    /// Random weights with this seed instead of the trained model.
    #[arg(long, value_name = "SEED")]
    random_weights: Option<u64>,
    /// Model directory (trained weights); a relative path missing here is looked up in the parent
    /// directories.
    #[arg(long, default_value = "models/default")]
    model: PathBuf,
    /// Give up when no outcome arrives for this long.
    #[arg(long, default_value_t = 120)]
    timeout_s: u64,
    #[command(flatten)]
    trace: crate::trace::TraceArgs,
}

pub fn run(args: Args) -> Result<()> {
    ensure!(args.frames > 0, "--frames must be at least 1");
    ensure!(
        args.width > 0 && args.height > 0,
        "--width and --height must be positive"
    );
    let graph = demo::Args {
        frames: Some(args.frames + args.warmup),
        width: Some(args.width),
        height: Some(args.height),
        categories: ["banana", "cup", "knife", "apple", "mouse"]
            .map(String::from)
            .to_vec(),
        model: crate::model_dir::resolve(&args.model),
        random_weights: args.random_weights,
        model_config: None,
        seed: 1,
        json: None,
        timeout_s: args.timeout_s,
        replay: None,
        record: None,
        print_graph: false,
        service: None,
        service_args: Vec::new(),
        trace: args.trace.clone(),
    };
    let mut results = demo::run_graph(&graph, true)?;
    // The trace (written by run_graph) keeps the warm-up frames; the table does not.
    results.retain(|r| r.seq >= args.warmup);
    let table = demo::latency_table(&results);
    println!(
        "{}×{}, {} frames ({} outcomes) after {} warm-up frame(s)",
        args.width,
        args.height,
        args.frames,
        results.len(),
        args.warmup
    );
    print!("{}", latency::format_table("stage (ms)", &table));
    let hops = latency::hop_table(results.iter().map(|r| &r.header));
    print!("{}", latency::format_table("hop (ms)", &hops));
    if let Some(path) = &args.json {
        let latency = latency::latency_json(&table);
        let doc = serde_json::json!({
            "width": args.width,
            "height": args.height,
            "frames": args.frames,
            "warmup": args.warmup,
            "latency_ms": latency,
            "hops_ms": latency::latency_json(&hops),
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
