//! `sketchgrasp bench pipeline`: the real process graph (the demo's, through `demo::run_graph`)
//! at a chosen resolution; end-to-end and per-stage latency from the header stamps (HDR
//! histograms, `demo::latency_table`); `--trace` writes the run's timeline. Stages are each service's received → published; end to
//! end is the camera's publish to the executor's publish.

use crate::demo;
use anyhow::{ensure, Context, Result};
use sketchgrasp_ipc_types::Stage;
use sketchgrasp_profile::latency;
use sketchgrasp_profile::Duty;
use std::path::PathBuf;
use std::time::Duration;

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
    /// The architecture for `--random-weights`, e.g. `models/paper-1280x720.toml` (the paper's
    /// network at the paper's camera size) [default: the model directory's `model.toml`].
    #[arg(long, value_name = "FILE", requires = "random_weights")]
    model_config: Option<PathBuf>,
    /// Model directory (trained weights); a relative path missing here is looked up in the parent
    /// directories.
    #[arg(long, default_value = "models/default")]
    model: PathBuf,
    /// Give up when no outcome arrives for this long.
    #[arg(long, default_value_t = 120)]
    timeout_s: u64,
    #[command(flatten)]
    trace: crate::trace::TraceArgs,
    /// What tracing costs, within this one run: sample `/proc` (all that `--trace` adds) only in
    /// alternate windows of this many seconds, and compare the end-to-end latency of the frames
    /// wholly inside traced windows with those wholly inside untraced ones.
    #[arg(long, value_name = "SECONDS")]
    trace_duty: Option<f64>,
}

pub fn run(args: Args) -> Result<()> {
    ensure!(args.frames > 0, "--frames must be at least 1");
    ensure!(
        args.width > 0 && args.height > 0,
        "--width and --height must be positive"
    );
    let duty = match args.trace_duty {
        Some(s) if s.is_finite() && s > 0.0 => Some(Duty {
            anchor_ns: sketchgrasp_service_runtime::now_ns(),
            period: Duration::from_secs_f64(s),
        }),
        Some(s) => anyhow::bail!("--trace-duty must be a positive number of seconds, not {s}"),
        None => None,
    };
    let graph = demo::Args {
        frames: Some(args.frames + args.warmup),
        width: Some(args.width),
        height: Some(args.height),
        categories: ["banana", "cup", "knife", "apple", "mouse"]
            .map(String::from)
            .to_vec(),
        weights: sketchgrasp_service_runtime::ModelArgs {
            model: crate::model_dir::resolve(&args.model),
            random_weights: args.random_weights,
            model_config: args.model_config.as_deref().map(crate::model_dir::resolve),
        },
        seed: 1,
        source: Default::default(),
        json: None,
        timeout_s: args.timeout_s,
        replay: None,
        record: None,
        two_hosts: false,
        print_graph: false,
        service: None,
        service_args: Vec::new(),
        trace: crate::trace::TraceArgs {
            duty,
            ..args.trace.clone()
        },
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
    let split = duty.map(|d| DutySplit::of(&results, d));
    if let Some(d) = &split {
        println!(
            "--trace-duty {} s: traced windows {} frames, end to end p50 {:.2} ms p99 {:.2} ms; untraced {} frames, p50 {:.2} ms p99 {:.2} ms; Δ p50 {:+.2} %",
            d.period_s, d.traced.frames, d.traced.p50, d.traced.p99, d.untraced.frames,
            d.untraced.p50, d.untraced.p99, d.delta_p50_pct().unwrap_or(f64::NAN)
        );
    }
    if let Some(path) = &args.json {
        let latency = latency::latency_json(&table);
        let doc = serde_json::json!({
            "width": args.width,
            "height": args.height,
            "frames": args.frames,
            "warmup": args.warmup,
            "latency_ms": latency,
            "hops_ms": latency::latency_json(&hops),
            "trace_duty": split.as_ref().map(DutySplit::json),
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// End to end of the frames wholly inside one kind of window: how many, p50 and p99 in ms.
struct Side {
    frames: usize,
    p50: f64,
    p99: f64,
}

impl Side {
    fn of(e2e_ns: &[u64]) -> Self {
        let [p50, _, p99, _] = latency::quantiles_ms(e2e_ns);
        Self {
            frames: e2e_ns.len(),
            p50,
            p99,
        }
    }
}

/// The frames wholly inside traced windows against those wholly inside untraced ones (frames
/// that span a switch are left out).
struct DutySplit {
    period_s: f64,
    traced: Side,
    untraced: Side,
}

impl DutySplit {
    fn of(results: &[demo::FrameResult], duty: Duty) -> Self {
        let (mut traced, mut untraced) = (Vec::new(), Vec::new());
        for r in results {
            let h = &r.header;
            let (from, to) = (
                h.stamp(Stage::Camera).published_ns,
                h.stamp(Stage::GraspExecutor).published_ns,
            );
            match (latency::end_to_end_ns(h), duty.traced_span(from, to)) {
                (Some(e), Some(true)) => traced.push(e),
                (Some(e), Some(false)) => untraced.push(e),
                _ => {}
            }
        }
        Self {
            period_s: duty.period.as_secs_f64(),
            traced: Side::of(&traced),
            untraced: Side::of(&untraced),
        }
    }

    /// Traced p50 against untraced p50, in percent; `None` when a side has no frames.
    fn delta_p50_pct(&self) -> Option<f64> {
        (self.traced.frames > 0 && self.untraced.frames > 0)
            .then(|| 100.0 * (self.traced.p50 / self.untraced.p50 - 1.0))
    }

    fn json(&self) -> serde_json::Value {
        let side = |s: &Side| serde_json::json!({"frames": s.frames, "p50": s.p50, "p99": s.p99});
        serde_json::json!({
            "period_s": self.period_s,
            "traced": side(&self.traced),
            "untraced": side(&self.untraced),
            "delta_p50_pct": self.delta_p50_pct(),
        })
    }
}
