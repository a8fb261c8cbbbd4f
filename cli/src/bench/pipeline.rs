//! `sketchgrasp bench pipeline`: the real process graph (the demo's, through `demo::run_graph`)
//! at a chosen resolution; end-to-end and per-stage latency from the header stamps (HDR
//! histograms, `demo::latency_table`). Stages are each service's received → published; end to
//! end is the camera's publish to the executor's publish.

use crate::demo;
use anyhow::{ensure, Context, Result};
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
    /// Write {"width", "height", "frames", "latency_ms": {STAGE: {"p50", "p90", "p99", "max"},
    /// "end_to_end": {...}}} here.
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
}

pub fn run(args: Args) -> Result<()> {
    ensure!(args.frames > 0, "--frames must be at least 1");
    ensure!(
        args.width > 0 && args.height > 0,
        "--width and --height must be positive"
    );
    let graph = demo::Args {
        frames: Some(args.frames),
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
    };
    let results = demo::run_graph(&graph, true)?;
    let table = demo::latency_table(&results);
    println!(
        "{}×{}, {} frames ({} outcomes)",
        args.width,
        args.height,
        args.frames,
        results.len()
    );
    println!(
        "{:<16} {:>9} {:>9} {:>9} {:>9}",
        "stage (ms)", "p50", "p90", "p99", "max"
    );
    for (name, v) in &table {
        println!(
            "{name:<16} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
            v[0], v[1], v[2], v[3]
        );
    }
    if let Some(path) = &args.json {
        let latency = demo::latency_json(&table);
        let doc = serde_json::json!({
            "width": args.width,
            "height": args.height,
            "frames": args.frames,
            "latency_ms": latency,
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
