//! `sketchgrasp replay FILE.mcap --prefix P [--rate R] [--loop] [--start S] [--topics ...]
//! [--max-speed]`: stands in for the camera and the sketch source, republishing the recording's
//! frames and queries into the run's services. A damaged recording (truncated, or without its
//! summary) replays what is readable, after a warning. `sketchgrasp demo --replay FILE` runs the
//! whole graph on a recording instead.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use sketchgrasp_recorder::replayer::{ReplayOptions, Replayer};
use sketchgrasp_recording::reader::{Health, Recording};
use sketchgrasp_recording::replay;

#[derive(clap::Args)]
pub struct Args {
    /// The recording.
    pub file: PathBuf,
    /// iceoryx2 prefix of the run to publish into.
    #[arg(long)]
    pub prefix: String,
    /// Speed factor on the recorded timing.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Start over at the end, until Ctrl-C.
    #[arg(long = "loop")]
    pub looped: bool,
    /// Skip this many seconds from the start (the sketch current at that point still goes out).
    #[arg(long, default_value_t = 0.0)]
    pub start: f64,
    /// Services to replay: camera/frame, sketch/query (default both).
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// As fast as the pipeline takes frames, never dropping one: waits for each frame's
    /// grasp/detections before the next.
    #[arg(long, conflicts_with = "rate")]
    pub max_speed: bool,
    /// With --max-speed: seconds to wait for a frame's detections.
    #[arg(long, default_value_t = 60.0)]
    pub ack_timeout: f64,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.start.is_finite() && args.start >= 0.0,
        "--start must be a non-negative number of seconds, got {}",
        args.start
    );
    anyhow::ensure!(
        args.ack_timeout.is_finite() && args.ack_timeout > 0.0,
        "--ack-timeout must be a positive number of seconds"
    );
    let rec = Recording::open(&args.file)
        .with_context(|| format!("cannot replay {}", args.file.display()))?;
    if *rec.health() == Health::NoSummary {
        eprintln!(
            "warning: {} has no summary (its recorder did not finish); replaying what a linear scan reads",
            args.file.display()
        );
    }
    let loaded = replay::load(
        &rec,
        &replay::Selection {
            services: args.topics.clone(),
            start_offset_ns: (args.start * 1e9) as u64,
        },
    )
    .with_context(|| format!("cannot replay {}", args.file.display()))?;
    if let Some(w) = &loaded.warning {
        eprintln!(
            "warning: {w}; replaying the {} readable messages",
            loaded.items.len()
        );
    }
    let stats = Replayer::new(&args.prefix, &loaded.items, args.max_speed)?.run(
        &loaded.items,
        &ReplayOptions {
            rate: args.rate,
            looped: args.looped,
            max_speed: args.max_speed,
            ack_timeout: Duration::from_secs_f64(args.ack_timeout),
        },
    );
    // The replayer's node is gone: the last process of a run removes what iceoryx2 keeps.
    sketchgrasp_service_runtime::remove_run_leftovers_if_unused(&args.prefix)?;
    let stats = stats?;
    println!(
        "replayed {} frames and {} queries ({} pass(es){})",
        stats.frames,
        stats.queries,
        stats.passes,
        if stats.interrupted {
            ", interrupted"
        } else {
            ""
        }
    );
    Ok(())
}
