//! `sketchgrasp demo`: the whole process graph on synthetic scenes and built-in sketches.
//!
//! The graph (camera, sketch source, both encoders, detector, executor) is spawned and supervised
//! through `sketchgrasp-launch` from a graph file this module writes (`launch/demo.toml` is the
//! same file at the defaults). The services run as this very binary in multi-call form
//! (`sketchgrasp demo --service camera -- ARGS`), so `cargo run --release -p sketchgrasp -- demo`
//! builds everything it spawns. The sketch source paces the loop one frame at a time
//! (lock-step); the demo subscribes to `grasp/outcome`, prints each frame, then a latency table
//! from the header stamps (HDR histograms) and the hit rate, shuts the graph down and checks
//! that no shared-memory file of the run is left.
//!
//! `--replay FILE.mcap` runs the same graph without camera and sketch source: this process
//! republishes the recording's frames and queries into their services at max speed (one frame in
//! flight, nothing dropped), so downstream services cannot tell replay from live. `--record
//! FILE.mcap` adds the recorder to the graph.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Parser;
use sketchgrasp_ipc_types::{
    depth_source, frame_source, names, outcome_status, GraspOutcome, Header, Stage,
};
use sketchgrasp_profile::latency;
use sketchgrasp_recorder::replayer::{ReplayOptions, Replayer};
use sketchgrasp_recording::reader::{Health, Recording};
use sketchgrasp_recording::replay::{self, Item, Timed};
use sketchgrasp_service_runtime::{Exit, Flow, Input, ModelArgs, Runtime, RuntimeError, Wake};

#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// Frames to run [default: 20; with --replay: every recorded frame].
    #[arg(long)]
    pub frames: Option<u64>,
    /// Frame width [default: the model's trained input width; 640 with --random-weights].
    #[arg(long)]
    pub width: Option<u32>,
    /// Frame height [default: the model's trained input height; 480 with --random-weights].
    #[arg(long)]
    pub height: Option<u32>,
    /// Sketched categories, in turn.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "banana,cup,knife,apple,mouse"
    )]
    pub categories: Vec<String>,
    /// The network: `--model DIR` (a relative path missing here is looked up in the parent
    /// directories), or `--random-weights SEED [--model-config FILE]`.
    #[command(flatten)]
    pub weights: ModelArgs,
    /// Scene seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Camera source: synthetic scenes [default], a folder of images or a GStreamer pipeline
    /// (frames from outside the synthetic world have no ground truth: no hit rate).
    #[command(flatten)]
    pub source: sketchgrasp_camera::SourceArgs,
    /// Write the frames, hit rate and latency table as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Give up when no outcome arrives for this long.
    #[arg(long, default_value_t = 120)]
    pub timeout_s: u64,
    /// Run the graph on this recording's camera frames and sketch queries instead of the camera
    /// and sketch source (frame size and sketches come from the file).
    #[arg(long, value_name = "FILE.mcap", conflicts_with_all = ["width", "height", "seed", "categories", "print_graph"])]
    pub replay: Option<PathBuf>,
    /// Also record the run (frames, queries, detections, commands, outcomes) to this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Split the graph across two hosts on this machine (root only): two network namespaces
    /// joined by a veth pair, camera and image encoder on host a, the rest on host b, the
    /// crossing topics over Zenoh; prints the cross-host hop, removes everything on exit.
    #[arg(long)]
    pub two_hosts: bool,
    /// Print the graph file for the service binaries (what `launch/demo.toml` holds) and exit.
    #[arg(long)]
    pub print_graph: bool,
    /// Run one service instead (multi-call form used by the graph): `--service NAME -- ARGS`.
    #[arg(long, hide = true)]
    pub service: Option<String>,
    #[arg(last = true, hide = true)]
    pub service_args: Vec<String>,
    #[command(flatten)]
    pub trace: crate::trace::TraceArgs,
}

/// Frames a live demo runs when `--frames` is not given.
pub const DEFAULT_FRAMES: u64 = 20;

/// What the recorder records with `--record`: everything but the feature tensors.
const RECORDED: &str = "camera/frame,sketch/query,grasp/detections,grasp/command,grasp/outcome";

impl Args {
    /// `--frames`, or its live default.
    pub fn frame_count(&self) -> u64 {
        self.frames.unwrap_or(DEFAULT_FRAMES)
    }

    /// Fills the frame size from the model's `[input]` (the size it was trained at), so the
    /// camera feeds what the network expects; random weights default to 640×480.
    pub fn with_resolved_size(mut self) -> anyhow::Result<Self> {
        // A replay's frame size is the recording's, read when it is loaded.
        if self.replay.is_some() || (self.width.is_some() && self.height.is_some()) {
            return Ok(self);
        }
        let (w, h) = crate::model_dir::input_size(&self.weights)?;
        self.width.get_or_insert(w);
        self.height.get_or_insert(h);
        Ok(self)
    }
}

/// Runs a service in this process (the multi-call form).
fn run_service(name: &str, args: &[String]) -> anyhow::Result<()> {
    let argv = std::iter::once(format!("sketchgrasp-{name}")).chain(args.iter().cloned());
    match name {
        "camera" => sketchgrasp_camera::run(sketchgrasp_camera::Args::try_parse_from(argv)?),
        "sketch-source" => {
            sketchgrasp_sketch_source::run(sketchgrasp_sketch_source::Args::try_parse_from(argv)?)
        }
        "sketch-encoder" => {
            sketchgrasp_sketch_encoder::run(sketchgrasp_sketch_encoder::Args::try_parse_from(argv)?)
        }
        "image-encoder" => {
            sketchgrasp_image_encoder::run(sketchgrasp_image_encoder::Args::try_parse_from(argv)?)
        }
        "grasp-detector" => {
            sketchgrasp_grasp_detector::run(sketchgrasp_grasp_detector::Args::try_parse_from(argv)?)
        }
        "grasp-executor" => {
            sketchgrasp_grasp_executor::run(sketchgrasp_grasp_executor::Args::try_parse_from(argv)?)
        }
        "recorder" => sketchgrasp_recorder::run(&sketchgrasp_recorder::Args::try_parse_from(argv)?)
            .map(|_| ()),
        "station" => sketchgrasp_station::run(sketchgrasp_station::Args::try_parse_from(argv)?),
        "bridge" => sketchgrasp_bridge::run(sketchgrasp_bridge::Args::try_parse_from(argv)?),
        other => bail!("unknown service {other:?}"),
    }
}

/// How the graph's nodes are started.
pub enum Launch {
    /// `sketchgrasp demo --service camera -- ...` with `sketchgrasp` found next to the launcher
    /// (the standalone graph files: the one binary the README's build makes).
    Binaries,
    /// `EXE demo --service camera -- ...` (what `sketchgrasp demo` uses).
    MultiCall(PathBuf),
}

impl Launch {
    /// The executable and the leading arguments that start service `name`.
    pub fn command(&self, name: &str) -> (String, Vec<String>) {
        let exe = match self {
            Launch::Binaries => "sketchgrasp".to_string(),
            Launch::MultiCall(exe) => exe.display().to_string(),
        };
        let argv = ["demo", "--service", name, "--"].map(String::from).to_vec();
        (exe, argv)
    }
}

/// One node of the demo graph: name, args, inputs, outputs, ready line, extra TOML.
type NodeRow<'a> = (&'a str, Vec<String>, &'a str, &'a str, &'a str, &'a str);

/// The demo graph as a launch file. `launch/demo.toml` is this at the defaults with binaries.
pub fn graph_toml(args: &Args, prefix: Option<&str>, launch: &Launch) -> String {
    let model = crate::model_dir::service_flags(&args.weights);
    let w = args.width.unwrap_or(640).to_string();
    let h = args.height.unwrap_or(480).to_string();
    let frames = args.frame_count();
    let every = (frames / args.categories.len().max(1) as u64).max(1);
    let mut sketch_args: Vec<String> = Vec::new();
    for c in &args.categories {
        sketch_args.extend(["--sketch".into(), format!("human:{c}:testA:0")]);
    }
    sketch_args.extend([
        "--every".into(),
        every.to_string(),
        "--lockstep".into(),
        "--frames".into(),
        frames.to_string(),
    ]);
    if args.two_hosts {
        // A frame lost with the link, or to a restart on the other host (whose ready event does
        // not cross), is re-triggered after 500 ms rather than the one-host default of 5 s.
        sketch_args.extend(["--frame-timeout-ms".into(), "500".into()]);
    }
    // The first trigger waits for every other node, the recorder included.
    let mut first = vec![
        "camera",
        "sketch-encoder",
        "image-encoder",
        "grasp-detector",
        "grasp-executor",
    ];
    if args.record.is_some() {
        first.push("recorder");
    }
    let after = format!(
        "after = [{}]\n",
        first
            .iter()
            .map(|n| format!("\"{n}\""))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let mut nodes: Vec<NodeRow> = vec![
        (
            "camera",
            [
                s(&["--width", &w, "--height", &h, "--lockstep", "--seed"]),
                vec![args.seed.to_string()],
                args.source.to_argv(),
            ]
            .concat(),
            "\"sketch/query\"",
            "\"camera/frame\"",
            "camera ready",
            "",
        ),
        (
            "sketch-encoder",
            model.clone(),
            "\"sketch/query\"",
            "\"sketch/features\"",
            "sketch-encoder ready",
            "",
        ),
        (
            "image-encoder",
            [model.clone(), s(&["--max-width", &w, "--max-height", &h])].concat(),
            "\"camera/frame\"",
            "\"image/features\"",
            "image-encoder ready",
            "",
        ),
        (
            "grasp-detector",
            model.clone(),
            "\"image/features\", \"sketch/features\"",
            "\"grasp/detections\"",
            "grasp-detector ready",
            "",
        ),
        (
            "grasp-executor",
            vec![],
            "\"grasp/detections\", \"camera/frame\"",
            "\"grasp/command\", \"grasp/outcome\"",
            "grasp-executor ready",
            "",
        ),
        (
            "sketch-source",
            sketch_args,
            "\"grasp/outcome\"",
            "\"sketch/query\"",
            "sketch-source ready",
            &after,
        ),
    ];
    if let Some(out) = &args.record {
        let recorder = (
            "recorder",
            vec![
                "--out".into(),
                out.display().to_string(),
                "--topics".into(),
                RECORDED.into(),
            ],
            "\"camera/frame\", \"sketch/query\", \"grasp/detections\", \"grasp/command\", \"grasp/outcome\"",
            "",
            "[recorder] recording",
            "",
        );
        nodes.insert(nodes.len() - 1, recorder);
    }
    if args.replay.is_some() {
        // This process publishes camera/frame and sketch/query from the recording.
        nodes.retain(|n| n.0 != "camera" && n.0 != "sketch-source");
    }
    let quote = |v: &[String]| {
        v.iter()
            .map(|a| format!("\"{}\"", a.replace('\\', "\\\\").replace('"', "\\\"")))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut out = String::from(
        "# The demo graph: synthetic camera, built-in sketches, the network, the simulated robot.\n\
         # `sketchgrasp launch launch/demo.toml` runs each service through the `sketchgrasp` binary;\n\
         # `sketchgrasp demo` writes the same graph with its own flags.\n\n[graph]\nname = \"demo\"\n",
    );
    out += &format!("prefix = \"{}\"\n", prefix.unwrap_or("auto"));
    out += "search_path = [\"../target/release\", \"../target/debug\"]\n";
    out += "sigint_grace_s = 5.0\nsigterm_grace_s = 3.0\nclean_stale_shm = true\n";
    if args.replay.is_some() {
        out +=
            "external_inputs = [\"camera/frame\", \"sketch/query\"]  # published by the replay\n";
    }
    for (name, node_args, inputs, outputs, ready, extra) in nodes {
        let (exe, mut argv) = launch.command(name);
        argv.extend(s(&["--prefix", "{prefix}", "--name", "{node}"]));
        argv.extend(node_args);
        // A restarted recorder would start its file over.
        let restart = if name == "sketch-source" || name == "recorder" {
            "restart = \"never\"\n".to_string()
        } else {
            "restart = \"on-failure\"\nrestart_delay_s = 0.2\nmax_restarts = 5\nrestart_window_s = 60.0\n"
                .to_string()
        };
        out += &format!(
            "\n[[node]]\nname = \"{name}\"\nexecutable = \"{}\"\nargs = [{}]\n{restart}{extra}inputs = [{inputs}]\noutputs = [{outputs}]\nready = {{ log_line = \"{ready}\", timeout_s = 120.0 }}\n",
            exe.replace('\\', "\\\\"),
            quote(&argv),
        );
    }
    out
}

/// One frame's result as the demo reports it.
#[derive(Clone, Debug)]
pub struct FrameResult {
    pub seq: u64,
    pub category: String,
    pub grasp: Option<sketchgrasp_ipc_types::GraspRect>,
    pub hit: bool,
    pub status: u32,
    /// Where the executor took the grasp's depth from ([`depth_source`]).
    pub depth_source: u32,
    pub header: Header,
}

/// A recording loaded for `--replay`: what to publish and which frames to expect back.
struct ReplaySource {
    items: Vec<Timed>,
    seqs: BTreeSet<u64>,
    width: u32,
    height: u32,
    /// Frames from the synthetic world, which the simulated robot can judge.
    synthetic: usize,
}

/// Reads `path` for replay: its frames (the first `limit`) with the queries before them.
fn load_replay(path: &Path, limit: Option<u64>) -> anyhow::Result<ReplaySource> {
    let what = || format!("cannot replay {}", path.display());
    let rec = Recording::open(path).with_context(what)?;
    if *rec.health() == Health::NoSummary {
        eprintln!(
            "warning: {} has no summary (its recorder did not finish); replaying what a linear scan reads",
            path.display()
        );
    }
    let loaded = replay::load(&rec, &replay::Selection::default()).with_context(what)?;
    if let Some(w) = &loaded.warning {
        eprintln!("warning: {w}; replaying the readable messages");
    }
    let mut src = ReplaySource {
        items: Vec::new(),
        seqs: BTreeSet::new(),
        width: 0,
        height: 0,
        synthetic: 0,
    };
    let mut queries = 0;
    let mut duplicates = 0;
    for t in loaded.items {
        match &t.item {
            Item::Query(_) => queries += 1,
            Item::Frame(f) => {
                if limit.is_some_and(|n| src.seqs.len() as u64 >= n) {
                    break;
                }
                if queries == 0 {
                    bail!(
                        "{}: frame {} comes before any sketch query, so the detector would have nothing to look for",
                        path.display(),
                        f.header.seq
                    );
                }
                // Outcomes are matched to frames by seq: a repeated seq (a restarted camera) is
                // replayed once.
                if !src.seqs.insert(f.header.seq) {
                    duplicates += 1;
                    continue;
                }
                let m = &f.header.frame;
                src.width = src.width.max(m.width);
                src.height = src.height.max(m.height);
                src.synthetic += (m.source == frame_source::SYNTHETIC) as usize;
            }
        }
        src.items.push(t);
    }
    // Queries after the last replayed frame would change nothing.
    while matches!(
        src.items.last(),
        Some(Timed {
            item: Item::Query(_),
            ..
        })
    ) {
        src.items.pop();
    }
    if duplicates > 0 {
        eprintln!("warning: {duplicates} frame(s) repeat an earlier seq and are skipped");
    }
    if src.seqs.is_empty() {
        bail!(
            "{}: the recording has no camera frames (record camera/frame to replay it)",
            path.display()
        );
    }
    Ok(src)
}

/// The replay half of `--replay`: a thread that owns the replay's iceoryx2 ports (they are not
/// `Send`), opens them, waits for `go`, publishes at max speed, and keeps the ports until
/// [`Feeder::finish`] (the executor may still hold the last frames).
struct Feeder {
    go: mpsc::Sender<()>,
    release: mpsc::Sender<()>,
    thread: std::thread::JoinHandle<anyhow::Result<Replayed>>,
}

/// When (monotonic ns) the replay thread published each frame, by seq.
struct Replayed {
    published: BTreeMap<u64, u64>,
}

impl Feeder {
    fn start(prefix: &str, items: Vec<Timed>, ack_timeout: Duration) -> anyhow::Result<Self> {
        let (ready_tx, ready_rx) = mpsc::channel();
        let (go, go_rx) = mpsc::channel();
        let (release, release_rx) = mpsc::channel::<()>();
        let prefix = prefix.to_string();
        let thread = std::thread::spawn(move || {
            let replayer = match Replayer::new(&prefix, &items, true) {
                Ok(r) => {
                    let _ = ready_tx.send(None);
                    r
                }
                Err(e) => {
                    let _ = ready_tx.send(Some(format!("{e:#}")));
                    return Err(e);
                }
            };
            let mut published = BTreeMap::new();
            if go_rx.recv().is_err() {
                return Ok(Replayed { published });
            }
            let stats = replayer.run_observed(
                &items,
                &ReplayOptions {
                    max_speed: true,
                    ack_timeout,
                    ..Default::default()
                },
                |item, now| {
                    if let Item::Frame(f) = item {
                        published.entry(f.header.seq).or_insert(now);
                    }
                },
            );
            let _ = release_rx.recv();
            stats.map(|_| Replayed { published })
        });
        let feeder = Self {
            go,
            release,
            thread,
        };
        match ready_rx.recv() {
            Ok(None) => Ok(feeder),
            Ok(Some(e)) => {
                let _ = feeder.finish();
                bail!("opening the replay's ports: {e}")
            }
            Err(_) => bail!("the replay thread ended before opening its ports"),
        }
    }

    fn finish(self) -> anyhow::Result<Replayed> {
        drop(self.go);
        drop(self.release);
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the replay thread panicked"))?
    }
}

/// Runs the graph and collects one outcome per frame (live: `--frames`; replay: the recorded
/// frames, at most `--frames`).
pub fn run_graph(args: &Args, quiet: bool) -> anyhow::Result<Vec<FrameResult>> {
    if args.frames == Some(0) || (args.replay.is_none() && args.categories.is_empty()) {
        bail!("--frames and --categories must not be empty");
    }
    let source = match &args.replay {
        Some(path) => Some(load_replay(path, args.frames)?),
        None => {
            for c in &args.categories {
                sketchgrasp_world::Category::from_name(c).map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            None
        }
    };
    crate::model_dir::require_weights(&args.weights)?;
    args.source.validate()?;
    let exe = std::env::current_exe().context("locating this executable")?;
    let prefix = format!("sgdemo_{}_", std::process::id());
    let dir = std::env::temp_dir().join(format!("sketchgrasp-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut args = args.clone();
    crate::model_dir::make_absolute(&mut args.weights)?;
    if let Some(out) = &args.record {
        // The recorder runs in the graph's directory.
        args.record = Some(std::path::absolute(out).with_context(|| format!("{}", out.display()))?);
    }
    let expected: BTreeSet<u64> = match &source {
        Some(src) => {
            args.width = Some(src.width);
            args.height = Some(src.height);
            if src.synthetic < src.seqs.len() {
                eprintln!(
                    "note: {} of {} recorded frames are not from the synthetic world: without its ground truth the simulated robot reports them unjudged (their grasps are still shown)",
                    src.seqs.len() - src.synthetic,
                    src.seqs.len()
                );
            }
            src.seqs.clone()
        }
        None => (0..args.frame_count()).collect(),
    };
    let text = graph_toml(&args, Some(&prefix), &Launch::MultiCall(exe));
    let file = dir.join("demo.toml");
    std::fs::write(&file, &text)?;
    // Subscribe before anything runs, so the first outcome cannot be missed.
    let rt = Runtime::new(&prefix, "demo")?;
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME)?;
    eprintln!("[demo] iceoryx2 prefix {prefix}");
    // This process collects the outcomes; the tracer only reads /proc beside it.
    let collector = args.trace.start(&prefix, false)?;
    // The replay's ports exist before the graph starts, as the camera's would.
    let feeder = match source {
        Some(src) => Some(Feeder::start(
            &prefix,
            src.items,
            Duration::from_secs(args.timeout_s),
        )?),
        None => None,
    };
    let plan = sketchgrasp_launch::Plan::from_file(&file)?;
    let mut options = sketchgrasp_launch::LaunchOptions::quiet();
    options.print_output = !quiet;
    let graph = sketchgrasp_launch::Launcher::start_with(plan, options)?;
    // Live, the sketch source waits for every node; a replay starts once all are ready.
    let started = match &feeder {
        Some(f) => graph
            .wait_ready(Duration::from_secs(args.timeout_s.max(120) + 30))
            .map_err(|e| anyhow::anyhow!("the graph did not start: {e}"))
            .map(|()| {
                let _ = f.go.send(());
            }),
        None => Ok(()),
    };
    let (results, failure, exit) = match &started {
        Ok(()) => collect_outcomes(&rt, &outcomes, &expected, args.timeout_s),
        Err(_) => (
            BTreeMap::new(),
            None,
            Ok(sketchgrasp_service_runtime::Exit::Stopped),
        ),
    };
    let outcome = graph.shutdown();
    let replayed = feeder.map(Feeder::finish);
    let collected = crate::trace::TraceArgs::stop(collector, &prefix);
    drop(outcomes);
    drop(rt);
    sketchgrasp_service_runtime::remove_run_leftovers(&prefix)?;
    let _ = std::fs::remove_dir_all(&dir);
    let left = sketchgrasp_service_runtime::run_leftovers(&prefix);
    if !left.is_empty() {
        bail!("the run left shared-memory files behind: {left:?}");
    }
    if !outcome.stuck.is_empty() {
        bail!("processes did not exit: {:?}", outcome.stuck);
    }
    started?;
    exit?;
    let replayed = match (failure, replayed) {
        (Some(f), Some(Err(e))) => bail!("{f}: the replay failed: {e:#}"),
        (Some(f), _) => bail!(f),
        (None, Some(Err(e))) => bail!("the replay failed: {e:#}"),
        (None, r) => r.transpose()?,
    };
    let mut results: Vec<FrameResult> = results.into_values().collect();
    if let Some(r) = replayed {
        // The camera and sketch-source stamps are the recording's (another run, another time):
        // left out of the table; end to end starts when the replay published the frame.
        for f in &mut results {
            let h = &mut f.header;
            *h.stamp_mut(Stage::SketchSource) = Default::default();
            *h.stamp_mut(Stage::Camera) = sketchgrasp_ipc_types::StageStamp {
                published_ns: r.published.get(&f.seq).copied().unwrap_or(0),
                ..Default::default()
            };
        }
    }
    let headers: Vec<Header> = results.iter().map(|r| r.header).collect();
    args.trace.write(collected?, &headers, "demo")?;
    Ok(results)
}

/// Collects each expected frame's outcome, giving up when none comes for `timeout_s`: the
/// results, why it gave up (if it did) and how the loop ended (SIGINT, or done).
pub fn collect_outcomes(
    rt: &Runtime,
    outcomes: &Input<GraspOutcome>,
    expected: &BTreeSet<u64>,
    timeout_s: u64,
) -> (
    BTreeMap<u64, FrameResult>,
    Option<String>,
    Result<Exit, RuntimeError>,
) {
    let mut results: BTreeMap<u64, FrameResult> = BTreeMap::new();
    let mut failure = None;
    let exit = rt.run(
        &[outcomes.wait_with_deadline(Duration::from_secs(timeout_s))],
        None,
        |wake| {
            match wake {
                Wake::Input(_) => {
                    while let Ok(Some(s)) = outcomes.subscriber.receive() {
                        let h = *s.user_header();
                        let o = s.payload();
                        if !expected.contains(&h.seq) {
                            continue;
                        }
                        results.entry(h.seq).or_insert(FrameResult {
                            seq: h.seq,
                            category: h.category.as_str().to_string(),
                            grasp: (o.has_grasp == 1).then_some(o.grasp),
                            hit: o.status == outcome_status::HIT,
                            status: o.status,
                            depth_source: o.depth_source,
                            header: h,
                        });
                    }
                }
                Wake::Deadline(_) => {
                    failure = Some(format!(
                        "no outcome for {timeout_s} s after {} of {} frames",
                        results.len(),
                        expected.len()
                    ));
                    return Flow::Stop;
                }
                _ => {}
            }
            if results.len() >= expected.len() {
                Flow::Stop
            } else {
                Flow::Continue
            }
        },
    );
    (results, failure, exit)
}

/// The demo's latency table: p50/p90/p99/max in milliseconds per stage, then end to end.
pub fn latency_table(results: &[FrameResult]) -> Vec<latency::Row> {
    latency::latency_table(results.iter().map(|r| &r.header))
}

pub fn run(mut args: Args) -> anyhow::Result<()> {
    if let Some(name) = &args.service {
        return run_service(name, &args.service_args);
    }
    args.weights.model = crate::model_dir::resolve(&args.weights.model);
    let args = args.with_resolved_size()?;
    if args.print_graph {
        print!("{}", graph_toml(&args, None, &Launch::Binaries));
        return Ok(());
    }
    let (results, across) = if args.two_hosts {
        let (r, offset) = crate::two_hosts::run_graph(&args)?;
        (r, Some(offset))
    } else {
        (run_graph(&args, true)?, None)
    };
    for r in &results {
        let grasp = match &r.grasp {
            Some(g) => format!(
                "({:.0}, {:.0}) w {:.0} h {:.0} θ {:.0}° score {:.2}",
                g.x, g.y, g.w, g.h, g.theta_deg, g.score
            ),
            None => "none".into(),
        };
        println!(
            "frame {:>3}  query {:<12} grasp {:<48} {:<10} depth {}",
            r.seq,
            r.category,
            grasp,
            outcome_status::name(r.status),
            depth_source::name(r.depth_source)
        );
    }
    let table = latency_table(&results);
    print!("\n{}", latency::format_table("stage (ms)", &table));
    if let Some(offset) = &across {
        let hops = latency::hop_table(results.iter().map(|r| &r.header));
        print!("\n{}", latency::format_table("hop (ms)", &hops));
        println!(
            "image/features crossed from host a to host b through iceoryx2's link tunnel over Zenoh (TCP); so did camera/frame (to the executor), and sketch/query from b to a. Host a's stamps were moved onto host b's clock: {offset}; hops that cross carry that uncertainty."
        );
    }
    let hits = results.iter().filter(|r| r.hit).count();
    // Only synthetic frames have the ground truth the simulated robot judges by.
    let judged = results
        .iter()
        .filter(|r| r.header.frame.source == frame_source::SYNTHETIC)
        .count();
    let hit_rate = (judged > 0).then(|| hits as f64 / judged as f64);
    match hit_rate {
        Some(rate) => println!("\nhit rate: {hits}/{judged} = {:.1}%", 100.0 * rate),
        None => println!(
            "\nhit rate: n/a (no frame could be judged: the simulated robot needs the synthetic world's ground truth, which these frames lack)"
        ),
    }
    if judged > 0 && judged < results.len() {
        println!(
            "({} frame(s) not from the synthetic world: unjudged)",
            results.len() - judged
        );
    }
    if let Some(path) = &args.record {
        let info = Recording::open(path)
            .with_context(|| format!("reading back {}", path.display()))?
            .info();
        let n = |topic: &str| {
            info.topics
                .iter()
                .filter(|t| t.topic == topic)
                .map(|t| t.count)
                .sum::<u64>()
        };
        println!(
            "recorded {}: {} frames, {} queries, {} detections, {} outcomes",
            path.display(),
            n(sketchgrasp_recording::schemas::TOPIC_COLOR),
            n(sketchgrasp_recording::schemas::TOPIC_SKETCH_QUERY),
            n(sketchgrasp_recording::schemas::TOPIC_DETECTIONS),
            n(sketchgrasp_recording::schemas::TOPIC_OUTCOME),
        );
    }
    if let Some(path) = &args.json {
        let frames: Vec<serde_json::Value> = results
            .iter()
            .map(|r| {
                serde_json::json!({
                    "seq": r.seq,
                    "category": r.category,
                    "grasp": r.grasp.map(|g| serde_json::json!({
                        "x": g.x, "y": g.y, "w": g.w, "h": g.h,
                        "theta_deg": g.theta_deg, "score": g.score
                    })),
                    "hit": r.hit,
                    "status": outcome_status::name(r.status),
                })
            })
            .collect();
        let latency = latency::latency_json(&table);
        let doc =
            serde_json::json!({"frames": frames, "hit_rate": hit_rate, "latency_ms": latency});
        std::fs::write(path, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
