//! Per-stage latency timelines: the `--trace FILE.json` / `--trace-png FILE.png` options that
//! `demo`, `bench pipeline`, `launch` and `station` share, and `sketchgrasp trace RECORDING.mcap`,
//! which makes the same trace from a recording (its `/grasp/outcome` headers carry every stage's
//! stamps; `/sketchgrasp/processes`, when recorded, names the processes and their CPU and RSS).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use sketchgrasp_profile::png::{self, Window};
use sketchgrasp_profile::procs::{GraphProcess, ProcSample};
use sketchgrasp_profile::{Collected, Collector, Duty, Timeline};
use sketchgrasp_recording::reader::Recording;
use sketchgrasp_recording::{convert, schemas, stats};

/// The trace options of the commands that run a graph.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct TraceArgs {
    /// Write a Chrome trace-event JSON of the run (open it in ui.perfetto.dev or
    /// chrome://tracing): a track per process, a slice per stage per frame, flows, CPU% and RSS.
    #[arg(long, value_name = "FILE.json")]
    pub trace: Option<PathBuf>,
    /// Also draw the p99 frame of the run (end to end) and its neighbours as a PNG timeline.
    #[arg(long, value_name = "FILE.png")]
    pub trace_png: Option<PathBuf>,
    /// Sample `/proc` only in alternate windows (`bench pipeline --trace-duty`).
    #[arg(skip)]
    pub duty: Option<Duty>,
}

impl TraceArgs {
    pub fn wanted(&self) -> bool {
        self.trace.is_some() || self.trace_png.is_some() || self.duty.is_some()
    }

    /// Starts collecting beside the run under `prefix` when a trace is wanted. `outcomes`: also
    /// subscribe to `grasp/outcome` (commands that do not collect outcomes themselves).
    pub fn start(&self, prefix: &str, outcomes: bool) -> anyhow::Result<Option<Collector>> {
        if !self.wanted() {
            return Ok(None);
        }
        Collector::start_with_duty(prefix, outcomes, self.duty)
            .map(Some)
            .map_err(|e| anyhow::anyhow!(e))
    }

    /// Stops `collector`: call before the run's shared memory is removed (its node is the run's).
    /// When it was the run's last node, it removes what outlives the run, which the launcher
    /// could not while the collector was still there.
    pub fn stop(collector: Option<Collector>, prefix: &str) -> anyhow::Result<Option<Collected>> {
        let Some(c) = collector else {
            return Ok(None);
        };
        let got = c.finish().map_err(|e| anyhow::anyhow!(e))?;
        sketchgrasp_service_runtime::remove_run_leftovers_if_unused(prefix)?;
        Ok(Some(got))
    }

    /// Writes what was asked for from what was collected plus `headers` (outcome headers the
    /// caller collected itself).
    pub fn write(
        &self,
        got: Option<Collected>,
        headers: &[sketchgrasp_ipc_types::Header],
        source: &str,
    ) -> anyhow::Result<()> {
        let Some(mut got) = got.filter(|_| self.trace.is_some() || self.trace_png.is_some()) else {
            return Ok(());
        };
        got.headers.extend_from_slice(headers);
        write_outputs(
            &got,
            source,
            self.trace.as_deref(),
            self.trace_png.as_deref(),
            None,
            5,
        )
    }
}

/// Writes the JSON and/or the PNG of one run and prints where.
fn write_outputs(
    got: &Collected,
    source: &str,
    json: Option<&Path>,
    png_path: Option<&Path>,
    around: Option<u64>,
    frames: usize,
) -> anyhow::Result<()> {
    let t = match json {
        Some(path) => {
            let t = sketchgrasp_profile::write_trace(got, source, path)
                .map_err(|e| anyhow::anyhow!(e))?;
            eprintln!(
                "trace: {} ({} frames, {} processes, {} slices, {} flows) → {}",
                source,
                t.frames.len(),
                t.tracks.len(),
                t.slices.len(),
                t.flows.len(),
                path.display()
            );
            if got.collected_ns > 0 {
                eprintln!(
                    "trace: reading /proc took {:.1} ms of {:.1} s ({:.3} % of one core)",
                    got.sampling_ns as f64 / 1e6,
                    got.collected_ns as f64 / 1e9,
                    100.0 * got.sampling_ns as f64 / got.collected_ns as f64
                );
            }
            t
        }
        None => Timeline::build(&got.headers, &got.processes, &got.samples),
    };
    if let Some(path) = png_path {
        draw_png(&t, around, frames, source, path)?;
    }
    Ok(())
}

fn draw_png(
    t: &Timeline,
    around: Option<u64>,
    frames: usize,
    source: &str,
    path: &Path,
) -> anyhow::Result<()> {
    let p99 = t.frame_at_quantile(0.99);
    let (seq, what) = match (around, p99) {
        (Some(s), _) => (s, format!("frame {s}")),
        (None, Some(f)) => (
            f.seq,
            format!("the p99 frame (end to end), frame {}", f.seq),
        ),
        (None, None) => {
            bail!("no complete frame to draw: the trace has no frame from camera to executor")
        }
    };
    let Some(window) = Window::around(t, seq, frames) else {
        bail!("frame {seq} is not in the trace");
    };
    let marked = t
        .frames
        .iter()
        .find(|f| f.seq == seq)
        .map_or(0.0, |f| f.end_to_end_ns as f64 / 1e6);
    let title = format!(
        "{source}: {what} outlined, end to end {marked:.1} ms; {} frames shown",
        frames
    );
    png::draw(t, window, &title, path).map_err(|e| anyhow::anyhow!(e))?;
    eprintln!(
        "trace: {what} and its neighbours drawn → {}",
        path.display()
    );
    Ok(())
}

#[derive(clap::Args)]
pub struct Args {
    /// The recording (it needs /grasp/outcome; /sketchgrasp/processes adds pids, CPU and RSS).
    pub file: PathBuf,
    /// Chrome trace-event JSON to write (ui.perfetto.dev, chrome://tracing).
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,
    /// Draw a window of frames as a PNG timeline.
    #[arg(long, value_name = "FILE.png")]
    pub png: Option<PathBuf>,
    /// The frame the PNG centres on [default: the p99 frame, end to end].
    #[arg(long, value_name = "SEQ")]
    pub around: Option<u64>,
    /// Frames the PNG shows.
    #[arg(long, default_value_t = 5)]
    pub frames: usize,
}

/// Outcome headers and process readings of a recording.
pub fn load(path: &Path) -> anyhow::Result<Collected> {
    let rec = Recording::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut got = Collected::default();
    let mut bad = 0usize;
    for m in rec
        .messages()
        .with_context(|| format!("reading {}", path.display()))?
    {
        let m = m.with_context(|| format!("reading {}", path.display()))?;
        match m.channel.topic.as_str() {
            schemas::TOPIC_OUTCOME => match schemas::decode_outcome(&m.data)
                .map_err(|e| e.to_string())
                .and_then(|o| convert::header_to_ipc(&o.header).map_err(|e| e.to_string()))
            {
                Ok(h) => got.headers.push(h),
                Err(_) => bad += 1,
            },
            stats::TOPIC_PROCESSES => match stats::decode_processes(&m.data) {
                Ok(p) => {
                    for s in p.processes {
                        let gp = GraphProcess {
                            name: s.name.clone(),
                            pid: s.pid,
                        };
                        if !got.processes.contains(&gp) {
                            got.processes.push(gp);
                        }
                        got.samples.push(ProcSample {
                            t_ns: p.monotonic_ns,
                            name: s.name,
                            pid: s.pid,
                            cpu_percent: s.cpu_percent,
                            rss_bytes: (s.rss_mib * (1 << 20) as f64) as u64,
                        });
                    }
                }
                Err(_) => bad += 1,
            },
            _ => {}
        }
    }
    if bad > 0 {
        eprintln!(
            "warning: {bad} message(s) of {} could not be decoded and were skipped",
            path.display()
        );
    }
    if got.processes.is_empty() {
        // An older recording names no process: one track per stage, numbered in stage order.
        eprintln!(
            "note: {} has no {} topic: the tracks carry stage numbers, not pids",
            path.display(),
            stats::TOPIC_PROCESSES
        );
        for (i, stage) in sketchgrasp_ipc_types::Stage::ALL.iter().enumerate() {
            got.processes.push(GraphProcess {
                name: sketchgrasp_profile::timeline::stage_nodes(*stage)[0].to_string(),
                pid: i as u32 + 1,
            });
        }
    }
    Ok(got)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.out.is_none() && args.png.is_none() {
        bail!("nothing to write: pass --out FILE.json and/or --png FILE.png");
    }
    let got = load(&args.file)?;
    if got.headers.is_empty() {
        bail!(
            "{} has no {} messages: record grasp/outcome to trace a run",
            args.file.display(),
            schemas::TOPIC_OUTCOME
        );
    }
    let source = args.file.display().to_string();
    write_outputs(
        &got,
        &source,
        args.out.as_deref(),
        args.png.as_deref(),
        args.around,
        args.frames,
    )
}
