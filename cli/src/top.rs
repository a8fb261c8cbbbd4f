//! `sketchgrasp top --prefix P`: a running graph's per-stage latency, live. It joins the run as
//! one more subscriber of `grasp/outcome` (whose header carries every stage's stamps; the graph
//! sends it anyway) and reads the processes' `/proc` entries: nothing is added to the graph's
//! path. Each second it redraws, over the last `--window-s` seconds: per stage p50/p90/p99/max,
//! rate (passages per second: the sketch stages run once per query), the frames the camera
//! numbered that never reached the executor (dropped), the transport hops, and per process CPU%
//! and RSS. `--once --json` prints one snapshot after `--listen-s` seconds and exits.

use std::collections::VecDeque;
use std::io::Write;
use std::time::Duration;

use anyhow::{bail, Context};
use serde_json::{json, Value};
use sketchgrasp_ipc_types::{names, GraspOutcome, Header, Stage};
use sketchgrasp_profile::latency::{self, quantiles_ms, stage_passages, END_TO_END};
use sketchgrasp_profile::procs::{graph_processes, ProcSample, Sampler};
use sketchgrasp_service_runtime::{now_ns, Flow, Runtime, Wake};

#[derive(clap::Args)]
pub struct Args {
    /// iceoryx2 prefix of the running graph (`demo`, `launch` and `station` print it at start:
    /// `iceoryx2 prefix sgdemo_1234_`).
    #[arg(long)]
    prefix: String,
    /// Print one snapshot and exit instead of the live view.
    #[arg(long)]
    once: bool,
    /// With --once: print the snapshot as JSON.
    #[arg(long, requires = "once")]
    json: bool,
    /// Seconds of frames the statistics cover (a rolling window).
    #[arg(long, default_value_t = 10.0)]
    window_s: f64,
    /// With --once: seconds to listen before the snapshot.
    #[arg(long, default_value_t = 3.0)]
    listen_s: f64,
    /// Seconds between redraws of the live view.
    #[arg(long, default_value_t = 1.0)]
    interval_s: f64,
}

/// The outcomes seen in the window and the last `/proc` readings.
struct State {
    window_ns: u64,
    started_ns: u64,
    /// (arrival, header), oldest first.
    frames: VecDeque<(u64, Header)>,
    procs: Vec<ProcSample>,
}

impl State {
    fn prune(&mut self, now: u64) {
        while self
            .frames
            .front()
            .is_some_and(|(t, _)| now.saturating_sub(*t) > self.window_ns)
        {
            self.frames.pop_front();
        }
    }

    fn snapshot(&self, prefix: &str, now: u64) -> Value {
        let span_s =
            (now.saturating_sub(self.started_ns).min(self.window_ns) as f64 / 1e9).max(1e-3);
        let headers: Vec<&Header> = self.frames.iter().map(|(_, h)| h).collect();
        let passages = stage_passages(headers.iter().copied());
        let mut stages = serde_json::Map::new();
        for stage in Stage::ALL {
            let Some(p) = passages.get(stage.name()) else {
                continue;
            };
            let durations: Vec<u64> = p.iter().map(|&(_, d)| d).collect();
            stages.insert(stage.name().into(), row(&durations, span_s));
        }
        let e2e: Vec<u64> = headers
            .iter()
            .filter_map(|h| latency::end_to_end_ns(h))
            .collect();
        if !e2e.is_empty() {
            stages.insert(END_TO_END.into(), row(&e2e, span_s));
        }
        let hops = latency::latency_json(&latency::hop_table(headers.iter().copied()));
        // Seqs the camera numbered between the completed ones, never completed.
        let mut seqs: Vec<u64> = headers.iter().map(|h| h.seq).collect();
        seqs.sort_unstable();
        seqs.dedup();
        let dropped: u64 = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum();
        let procs: Vec<Value> = self
            .procs
            .iter()
            .map(|p| {
                json!({"name": p.name, "pid": p.pid, "cpu_percent": p.cpu_percent,
                            "rss_mib": p.rss_bytes as f64 / (1 << 20) as f64})
            })
            .collect();
        json!({
            "prefix": prefix,
            "window_s": span_s,
            "frames": headers.len(),
            "dropped": dropped,
            "stages": stages,
            "hops_ms": hops,
            "processes": procs,
            "clock": "CLOCK_MONOTONIC",
        })
    }
}

fn row(durations_ns: &[u64], span_s: f64) -> Value {
    let q = quantiles_ms(durations_ns);
    json!({"p50_ms": q[0], "p90_ms": q[1], "p99_ms": q[2], "max_ms": q[3],
           "count": durations_ns.len(), "rate_hz": durations_ns.len() as f64 / span_s})
}

/// The snapshot as the live view's text.
fn render(s: &Value) -> String {
    let mut out = format!(
        "sketchgrasp top — {}   window {:.1} s, {} frames, {} dropped   (Ctrl-C quits)\n\n",
        s["prefix"].as_str().unwrap_or(""),
        s["window_s"].as_f64().unwrap_or(0.0),
        s["frames"],
        s["dropped"]
    );
    out += &format!(
        "{:<16} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "stage (ms)", "p50", "p90", "p99", "max", "rate Hz"
    );
    let names = Stage::ALL.iter().map(|s| s.name()).chain([END_TO_END]);
    for name in names {
        let r = &s["stages"][name];
        if r.is_null() {
            out += &format!("{name:<16} {:>9}\n", "-");
            continue;
        }
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        out += &format!(
            "{name:<16} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2}\n",
            f("p50_ms"),
            f("p90_ms"),
            f("p99_ms"),
            f("max_ms"),
            f("rate_hz")
        );
    }
    if let Some(hops) = s["hops_ms"].as_object() {
        out += &format!(
            "\n{:<16} {:>9} {:>9} {:>9} {:>9}\n",
            "hop (ms)", "p50", "p90", "p99", "max"
        );
        for (name, r) in hops {
            let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
            out += &format!(
                "{name:<16} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
                f("p50"),
                f("p90"),
                f("p99"),
                f("max")
            );
        }
    }
    out += &format!(
        "\n{:<16} {:>8} {:>9} {:>10}\n",
        "process", "pid", "cpu %", "rss MiB"
    );
    for p in s["processes"].as_array().into_iter().flatten() {
        out += &format!(
            "{:<16} {:>8} {:>9.1} {:>10.1}\n",
            p["name"].as_str().unwrap_or(""),
            p["pid"],
            p["cpu_percent"].as_f64().unwrap_or(0.0),
            p["rss_mib"].as_f64().unwrap_or(0.0)
        );
    }
    out
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ok = |v: f64| v.is_finite() && v > 0.0;
    if !ok(args.window_s) || !ok(args.listen_s) || !ok(args.interval_s) {
        bail!("--window-s, --listen-s and --interval-s must be positive numbers of seconds");
    }
    // Joining a prefix that has no graph would create the run's files: refuse instead.
    let running = graph_processes(&args.prefix)
        .with_context(|| format!("looking for the graph under prefix {:?}", args.prefix))?;
    if running.is_empty() {
        bail!(
            "no running graph under iceoryx2 prefix {:?} (demo, launch and station print theirs at start)",
            args.prefix
        );
    }
    let rt = Runtime::new(&args.prefix, "top")?;
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME)?;
    let me = std::process::id();
    let mut state = State {
        window_ns: (args.window_s * 1e9) as u64,
        started_ns: now_ns(),
        frames: VecDeque::new(),
        procs: Vec::new(),
    };
    let mut sampler = Sampler::default();
    let _ = sampler.sample(&args.prefix); // the first reading only sets the CPU baseline
    let tick = Duration::from_secs_f64(if args.once {
        args.listen_s
    } else {
        args.interval_s
    });
    let mut stdout = std::io::stdout();
    if !args.once {
        crossterm::execute!(
            stdout,
            crossterm::terminal::EnterAlternateScreen,
            crossterm::cursor::Hide
        )?;
    }
    let mut failure = None;
    let mut last = None;
    rt.run(&[outcomes.wait()], Some(tick), |wake| {
        match wake {
            // Drained at once: the outcome service never drops, a full buffer would hold the
            // executor.
            Wake::Input(_) => {
                while let Ok(Some(s)) = outcomes.subscriber.receive() {
                    state.frames.push_back((now_ns(), *s.user_header()));
                }
            }
            Wake::Tick => {
                let now = now_ns();
                state.prune(now);
                state.procs = sampler.sample(&args.prefix);
                state.procs.retain(|p| p.pid != me);
                let snap = state.snapshot(&args.prefix, now);
                if args.once {
                    last = Some(snap);
                    return Flow::Stop;
                }
                let text = render(&snap);
                let drawn = crossterm::execute!(
                    stdout,
                    crossterm::cursor::MoveTo(0, 0),
                    crossterm::terminal::Clear(crossterm::terminal::ClearType::All)
                )
                .and_then(|()| write!(stdout, "{}", text.replace('\n', "\r\n")))
                .and_then(|()| stdout.flush());
                if let Err(e) = drawn {
                    failure = Some(e);
                    return Flow::Stop;
                }
            }
            _ => {}
        }
        Flow::Continue
    })?;
    if !args.once {
        crossterm::execute!(
            stdout,
            crossterm::cursor::Show,
            crossterm::terminal::LeaveAlternateScreen
        )?;
    }
    if let Some(e) = failure {
        return Err(e).context("drawing the live view");
    }
    drop(outcomes);
    drop(rt);
    // The last process of a run removes what outlives it; the graph may have ended meanwhile.
    let _ = sketchgrasp_service_runtime::remove_run_leftovers_if_unused(&args.prefix);
    if let Some(snap) = last {
        if args.json {
            println!("{}", serde_json::to_string_pretty(&snap)?);
        } else {
            print!("{}", render(&snap));
        }
    }
    Ok(())
}
