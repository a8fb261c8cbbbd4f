//! The recorder process: an ordinary subscriber of any set of pipeline services that writes what
//! it receives into an MCAP file (see `sketchgrasp-recording` for the file contract and schemas).
//!
//! It never publishes and never slows the pipeline: it takes samples as they come, stamps each with
//! its own receive time (log time; one wall-clock reading at start plus the monotonic clock since,
//! so it never goes backwards), and uses the message's capture time as publish time. The image
//! overlays carry the capture time of their image, so Foxglove shows them on exactly that frame.
//! SIGINT/SIGTERM (Ctrl-C) end the loop and the file is finished: summary, index, rename from
//! `.mcap.active`.
//!
//! With `grasp/outcome` recorded it also writes, derived from what it receives, one
//! `/sketchgrasp/latency` message per outcome (the stages' durations from the header stamps) and
//! each second one `/sketchgrasp/processes` message (every process of the run, CPU% and RSS from
//! `/proc`); see `sketchgrasp_recording::stats`.
//!
//! ```no_run
//! use clap::Parser;
//! let args = sketchgrasp_recorder::Args::parse_from([
//!     "sketchgrasp-recorder", "--prefix", "sg_run1_", "--out", "run.mcap", "--exclude", "camera/frame",
//! ]);
//! let files = sketchgrasp_recorder::run(&args).unwrap();
//! ```

pub mod replayer;

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use sketchgrasp_ipc_types::{self as ipc, names};
use sketchgrasp_recording::convert;
use sketchgrasp_recording::model::{LogLevel, LogLine};
use sketchgrasp_recording::schemas::{self, Encoded};
use sketchgrasp_recording::stats;
use sketchgrasp_recording::writer::{McapWriter, Split, WriterOptions};
use sketchgrasp_service_runtime::{now_ns, unix_now_ns, Flow, Input, Runtime, Wake};

/// Services recorded when `--topics` is not given: everything but the feature tensors, which are
/// large (a 640×480 image's Fc is 4.9 MB per frame) and derived from the rest.
pub const DEFAULT_SERVICES: [&str; 5] = [
    names::CAMERA_FRAME,
    names::SKETCH_QUERY,
    names::GRASP_DETECTIONS,
    names::GRASP_COMMAND,
    names::GRASP_OUTCOME,
];

#[derive(clap::Args, Clone, Debug)]
pub struct RecordArgs {
    /// Output file; written as FILE.mcap.active and renamed when finished.
    #[arg(long)]
    pub out: PathBuf,
    /// Services to record (comma separated or repeated), e.g. `camera/frame,sketch/query`;
    /// default: all but the feature tensors.
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// Services not to record.
    #[arg(long, value_delimiter = ',')]
    pub exclude: Vec<String>,
    /// Start a new file after this many bytes (FILE_0000.mcap, FILE_0001.mcap, ...).
    #[arg(long, conflicts_with = "split_duration")]
    pub split_size: Option<u64>,
    /// Start a new file after this many seconds of recording.
    #[arg(long)]
    pub split_duration: Option<f64>,
}

/// Records pipeline services into an MCAP file
#[derive(clap::Parser, Clone, Debug)]
pub struct Args {
    /// iceoryx2 prefix of the run to record.
    #[arg(long)]
    pub prefix: String,
    /// Node name.
    #[arg(long, default_value = "recorder")]
    pub name: String,
    #[command(flatten)]
    pub record: RecordArgs,
}

/// A `--topics`/`--exclude` name that is not a pipeline service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownService {
    pub name: String,
}

impl std::fmt::Display for UnknownService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unknown service {:?}; the pipeline's services are: {}",
            self.name,
            names::ALL.join(", ")
        )
    }
}

impl std::error::Error for UnknownService {}

fn known(name: &str) -> Result<&'static str, UnknownService> {
    // Accept MCAP-style names too (`/camera/frame`), since that is what `info` shows.
    let bare = name.trim().trim_start_matches('/');
    names::ALL
        .into_iter()
        .find(|s| *s == bare)
        .ok_or_else(|| UnknownService {
            name: name.to_string(),
        })
}

/// The services to record, in stage order.
pub fn select_services(
    topics: &[String],
    exclude: &[String],
) -> Result<Vec<&'static str>, UnknownService> {
    let chosen: Vec<&'static str> = if topics.is_empty() {
        DEFAULT_SERVICES.to_vec()
    } else {
        topics.iter().map(|t| known(t)).collect::<Result<_, _>>()?
    };
    let excluded: Vec<&'static str> = exclude.iter().map(|t| known(t)).collect::<Result<_, _>>()?;
    Ok(names::ALL
        .into_iter()
        .filter(|s| chosen.contains(s) && !excluded.contains(s))
        .collect())
}

impl RecordArgs {
    pub fn writer_options(&self) -> anyhow::Result<WriterOptions> {
        let split = match (self.split_size, self.split_duration) {
            (Some(b), _) => Some(Split::Bytes(b)),
            (None, Some(s)) => {
                anyhow::ensure!(
                    s.is_finite() && s > 0.0,
                    "--split-duration must be a positive number of seconds, got {s}"
                );
                Some(Split::DurationNs((s * 1e9) as u64))
            }
            (None, None) => None,
        };
        Ok(WriterOptions {
            split,
            ..WriterOptions::default()
        })
    }
}

enum Port {
    Frame(Input<[u8]>),
    Query(Input<ipc::SketchQuery>),
    Features(Input<[f32]>, &'static str),
    Detections(Input<ipc::GraspDetections>),
    Command(Input<ipc::GraspCommand>),
    Outcome(Input<ipc::GraspOutcome>),
}

impl Port {
    fn open(rt: &Runtime, service: &'static str) -> anyhow::Result<Port> {
        Ok(match service {
            names::CAMERA_FRAME => Port::Frame(rt.slice_input::<u8>(service)?),
            names::SKETCH_QUERY => Port::Query(rt.input::<ipc::SketchQuery>(service)?),
            names::SKETCH_FEATURES | names::IMAGE_FEATURES => {
                Port::Features(rt.slice_input::<f32>(service)?, service)
            }
            names::GRASP_DETECTIONS => Port::Detections(rt.input::<ipc::GraspDetections>(service)?),
            names::GRASP_COMMAND => Port::Command(rt.input::<ipc::GraspCommand>(service)?),
            names::GRASP_OUTCOME => Port::Outcome(rt.input::<ipc::GraspOutcome>(service)?),
            other => anyhow::bail!("service {other:?} has no recorder"),
        })
    }

    fn attach(&self) -> sketchgrasp_service_runtime::Attach<'_> {
        match self {
            Port::Frame(i) => i.wait(),
            Port::Query(i) => i.wait(),
            Port::Features(i, _) => i.wait(),
            Port::Detections(i) => i.wait(),
            Port::Command(i) => i.wait(),
            Port::Outcome(i) => i.wait(),
        }
    }

    /// Takes every waiting sample, converts and encodes it. Bad samples are reported and skipped:
    /// a recorder must not die of one malformed message.
    fn drain(&self, out: &mut Vec<(Encoded, u64)>, bad: &mut Vec<String>) -> anyhow::Result<()> {
        macro_rules! each {
            ($input:expr, |$h:ident, $p:ident| $body:expr) => {
                while let Some(sample) = $input
                    .subscriber
                    .receive()
                    .map_err(|e| anyhow::anyhow!("receiving from {}: {e:?}", $input.service))?
                {
                    let $h = sample.user_header();
                    let $p = sample.payload();
                    let t = $h.capture_time_unix_ns;
                    let encoded: Result<Vec<Encoded>, String> = $body;
                    match encoded {
                        Ok(v) => out.extend(v.into_iter().map(|e| (e, t))),
                        Err(e) => bad.push(e),
                    }
                }
            };
        }
        match self {
            Port::Frame(i) => each!(i, |h, p| convert::frame_from_ipc(h, p)
                .map(|f| schemas::encode_frame(&f).into())
                .map_err(|e| e.to_string())),
            Port::Query(i) => each!(i, |h, p| convert::query_from_ipc(h, p)
                .map(|q| vec![schemas::encode_query(&q)])
                .map_err(|e| e.to_string())),
            Port::Features(i, service) => {
                let (topic, image) = if *service == names::IMAGE_FEATURES {
                    (schemas::TOPIC_IMAGE_FEATURES, true)
                } else {
                    (schemas::TOPIC_SKETCH_FEATURES, false)
                };
                each!(i, |h, p| Ok(vec![schemas::encode_tensor(
                    topic,
                    service,
                    &convert::features_from_ipc(h, p, image)
                )]))
            }
            Port::Detections(i) => each!(i, |h, p| Ok(schemas::encode_detections(
                &convert::detections_from_ipc(h, p)
            )
            .into())),
            Port::Command(i) => each!(i, |h, p| Ok(vec![schemas::encode_command(
                &convert::command_from_ipc(h, p)
            )])),
            Port::Outcome(i) => each!(i, |h, p| Ok(vec![
                schemas::encode_outcome(&convert::outcome_from_ipc(h, p)),
                stats::encode_latency(&latency_of(h)),
            ])),
        }
        Ok(())
    }
}

/// One frame's latency message, from the stamps its outcome header carries.
pub fn latency_of(h: &ipc::Header) -> stats::Latency {
    let mut out = stats::Latency {
        seq: h.seq,
        query_id: h.query_id,
        end_to_end_ms: sketchgrasp_profile::latency::end_to_end_ns(h).map(|ns| ns as f64 / 1e6),
        ..Default::default()
    };
    for stage in ipc::Stage::ALL {
        let s = h.stamp(stage);
        if s.received_ns == 0 || s.published_ns < s.received_ns {
            continue;
        }
        let ms = |a: u64, b: u64| b.saturating_sub(a) as f64 / 1e6;
        out.stages.insert(
            stage.name().to_string(),
            stats::StageLatency {
                received_ns: s.received_ns,
                computed_ns: s.computed_ns,
                published_ns: s.published_ns,
                duration_ms: ms(s.received_ns, s.published_ns),
                compute_ms: ms(s.received_ns, s.computed_ns),
            },
        );
    }
    for (hop, ns) in sketchgrasp_profile::latency::hop_gaps(h) {
        out.hops_ms.insert(hop.to_string(), ns as f64 / 1e6);
    }
    out
}

/// Every process of the run now, for `/sketchgrasp/processes`.
fn processes_of(
    sampler: &mut sketchgrasp_profile::procs::Sampler,
    prefix: &str,
) -> stats::Processes {
    let samples = sampler.sample(prefix);
    stats::Processes {
        monotonic_ns: samples.first().map_or_else(now_ns, |s| s.t_ns),
        processes: samples
            .into_iter()
            .map(|s| stats::ProcessStat {
                name: s.name,
                pid: s.pid,
                cpu_percent: s.cpu_percent,
                rss_mib: s.rss_bytes as f64 / (1 << 20) as f64,
            })
            .collect(),
    }
}

/// Log times: the wall clock read once, advanced by the monotonic clock, so a clock step (NTP)
/// cannot make the recording's time go backwards.
struct Clock {
    unix0: u64,
    mono0: u64,
}

impl Clock {
    fn new() -> Self {
        Self {
            unix0: unix_now_ns(),
            mono0: now_ns(),
        }
    }
    fn now(&self) -> u64 {
        self.unix0 + now_ns().saturating_sub(self.mono0)
    }
}

fn log_line(clock: &Clock, level: LogLevel, message: String) -> Encoded {
    schemas::encode_log(&LogLine {
        time_ns: clock.now(),
        level,
        name: "recorder".into(),
        message,
        file: file!().into(),
        line: line!(),
    })
}

/// Records until SIGINT/SIGTERM, then finishes the file(s) and returns their paths.
pub fn run(args: &Args) -> anyhow::Result<Vec<PathBuf>> {
    let services = select_services(&args.record.topics, &args.record.exclude)?;
    anyhow::ensure!(
        !services.is_empty(),
        "nothing to record: --exclude removed every selected service"
    );
    let options = args.record.writer_options()?;
    let mut writer = McapWriter::create(&args.record.out, options)
        .with_context(|| format!("cannot record to {}", args.record.out.display()))?;
    let rt = Runtime::new(&args.prefix, &args.name)?;
    let ports = services
        .iter()
        .map(|s| Port::open(&rt, s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let attachments: Vec<_> = ports.iter().map(Port::attach).collect();
    let clock = Clock::new();
    // Readiness line for launch files and tests: every subscriber exists from here on.
    println!(
        "[recorder] recording {} to {}",
        services.join(", "),
        args.record.out.display()
    );
    writer.write(
        &log_line(
            &clock,
            LogLevel::Info,
            format!("recording {}", services.join(", ")),
        ),
        clock.now(),
        clock.now(),
    )?;

    let mut failure: Option<anyhow::Error> = None;
    let mut batch = Vec::new();
    let mut bad = Vec::new();
    let mut written = 0u64;
    // A periodic chunk flush bounds what a killed recorder loses to about a second.
    let flush_every = Duration::from_secs(1);
    let mut record = |port: &Port, writer: &mut McapWriter| -> anyhow::Result<()> {
        port.drain(&mut batch, &mut bad)?;
        let now = clock.now();
        for (msg, publish) in batch.drain(..) {
            writer.write(&msg, now, publish)?;
            written += 1;
        }
        for e in bad.drain(..) {
            eprintln!("[recorder] skipped a bad message: {e}");
            writer.write(&log_line(&clock, LogLevel::Warning, e), now, now)?;
        }
        Ok(())
    };
    let with_stats = services.contains(&names::GRASP_OUTCOME);
    let mut sampler = sketchgrasp_profile::procs::Sampler::default();
    // Named at the first outcome too: then every stage is alive, and a run shorter than a tick
    // still gets its processes.
    let mut named = false;
    // A frame means nothing without the query it was taken under: when both wait, the query is
    // written first, so a replay never meets a frame before its query.
    let query_port = ports.iter().position(|p| matches!(p, Port::Query(_)));
    let exit = rt.run(&attachments, Some(flush_every), |wake| {
        let result = match wake {
            Wake::Input(i) => query_port
                .filter(|&q| q != i)
                .into_iter()
                .chain([i])
                .try_for_each(|p| record(&ports[p], &mut writer))
                .and_then(|()| {
                    if !with_stats || named || !matches!(ports[i], Port::Outcome(_)) {
                        return Ok(());
                    }
                    named = true;
                    let p = processes_of(&mut sampler, &args.prefix);
                    let now = clock.now();
                    Ok(writer.write(&stats::encode_processes(&p), now, now)?)
                }),
            Wake::Tick => {
                let mut r = Ok(());
                if with_stats {
                    let p = processes_of(&mut sampler, &args.prefix);
                    if !p.processes.is_empty() {
                        let now = clock.now();
                        r = writer.write(&stats::encode_processes(&p), now, now);
                    }
                }
                r.and_then(|()| writer.flush()).map_err(Into::into)
            }
            Wake::PeerDied(_) | Wake::Deadline(_) | Wake::PeerReady => Ok(()),
        };
        match result {
            Ok(()) => Flow::Continue,
            Err(e) => {
                failure = Some(e);
                Flow::Stop
            }
        }
    })?;
    if let Some(e) = failure {
        // Finish what was written before failing; the error still goes out.
        let _ = writer.finish();
        return Err(e);
    }
    // A stop signal can land while samples wait in the queues (the graph stops all at once, right
    // after the last outcome): record them too.
    for i in query_port.into_iter().chain(0..ports.len()) {
        record(&ports[i], &mut writer)?;
    }
    // A run shorter than a tick still names its processes once.
    if with_stats {
        let p = processes_of(&mut sampler, &args.prefix);
        if !p.processes.is_empty() {
            let now = clock.now();
            writer.write(&stats::encode_processes(&p), now, now)?;
        }
    }
    let now = clock.now();
    writer.write(
        &log_line(
            &clock,
            LogLevel::Info,
            format!("stopped ({exit:?}) after {written} messages"),
        ),
        now,
        now,
    )?;
    Ok(writer.finish()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn selection_defaults_filters_and_rejects_unknown_names() {
        assert_eq!(
            select_services(&[], &[]).unwrap(),
            DEFAULT_SERVICES.to_vec()
        );
        assert_eq!(
            select_services(&s(&["/image/features", "camera/frame"]), &[]).unwrap(),
            vec![names::CAMERA_FRAME, names::IMAGE_FEATURES]
        );
        assert_eq!(
            select_services(&[], &s(&["camera/frame"])).unwrap(),
            vec![
                names::SKETCH_QUERY,
                names::GRASP_DETECTIONS,
                names::GRASP_COMMAND,
                names::GRASP_OUTCOME
            ]
        );
        let err = select_services(&s(&["camera/frames"]), &[]).unwrap_err();
        assert!(err.to_string().contains("\"camera/frames\""), "{err}");
        assert!(err.to_string().contains("grasp/outcome"), "{err}");
        assert!(select_services(&[], &s(&["bogus"])).is_err());
    }
}
