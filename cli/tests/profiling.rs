//! Per-stage latency profiling on the real process graph (the tiny fixture architecture with random
//! weights, debug build): `demo --trace` and `trace RECORDING.mcap` write Chrome traces that an
//! independent parser (Python's json, `scripts/trace_check.py`) accepts — at least five named
//! processes with their real pids, every frame slice inside its frame's camera → executor span,
//! every flow started and ended, per-track time order, CPU% and RSS counters — and
//! `top --once --json` attached to a running graph sees every stage at a rate above zero, and
//! `launch --trace` writes a trace the checker accepts at SIGINT, leaving no shared memory.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use sketchgrasp_e2e::{forward_lines, Watchdog};
use sketchgrasp_service_runtime::run_leftovers;

const EXE: &str = env!("CARGO_BIN_EXE_sketchgrasp");
const TINY: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/tiny-model.toml"
);
/// Watchdog for each command.
const WATCHDOG: Duration = Duration::from_secs(240);

fn scripts() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts")
}

/// The checker venv's python (`scripts/python-env.sh`), or the system's python3 with a loud note:
/// the check needs only the standard library's json.
fn python() -> PathBuf {
    match Command::new("bash")
        .arg(scripts().join("python-env.sh"))
        .output()
    {
        Ok(out) if out.status.success() => {
            PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
        }
        _ => {
            eprintln!("\n!!! scripts/python-env.sh failed; checking with the system python3\n");
            PathBuf::from("python3")
        }
    }
}

fn trace_check(file: &Path) -> String {
    let out = Command::new(python())
        .arg(scripts().join("trace_check.py"))
        .arg(file)
        .args(["--min-pids", "5"])
        .output()
        .expect("run scripts/trace_check.py");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}: {text}", file.display());
    text
}

fn run(args: &[&str]) -> String {
    let child = Command::new(EXE)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sketchgrasp");
    let dog = Watchdog::arm(child.id(), WATCHDOG);
    let out = child.wait_with_output().unwrap();
    assert!(!dog.disarm(), "watchdog: {args:?} hung");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{args:?} failed:\n{text}");
    text
}

fn demo_args(frames: &str) -> Vec<String> {
    [
        "demo",
        "--random-weights",
        "3",
        "--model-config",
        TINY,
        "--width",
        "160",
        "--height",
        "128",
    ]
    .into_iter()
    .chain(["--frames", frames, "--timeout-s", "120"])
    .map(String::from)
    .collect()
}

#[test]
fn demo_trace_and_recording_trace_pass_the_independent_checker() {
    let dir = tempfile::tempdir().unwrap();
    let (json, rec) = (dir.path().join("demo.json"), dir.path().join("run.mcap"));
    let mut args = demo_args("10");
    args.extend(["--trace".into(), json.display().to_string()]);
    args.extend(["--record".into(), rec.display().to_string()]);
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = run(&argv);
    assert!(out.contains("trace: demo (10 frames"), "{out}");
    let checked = trace_check(&json);
    assert!(checked.contains("10 frames"), "{checked}");

    // The official Python mcap reader accepts the latency and process topics and their schemas.
    let py = python();
    if py != Path::new("python3") {
        let out = Command::new(&py)
            .arg(scripts().join("mcap_check.py"))
            .arg(&rec)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "mcap_check: {text}");
        assert!(text.contains("\"/sketchgrasp/latency\": 10"), "{text}");
    }
    // The same from the recording: its outcomes carry the stamps, its processes topic the pids.
    let info = run(&["info", &rec.display().to_string()]);
    assert!(
        info.contains("/sketchgrasp/latency") && info.contains("/sketchgrasp/processes"),
        "{info}"
    );
    assert!(
        info.contains("latency of 10 recorded outcomes") && info.contains("image_encoder"),
        "{info}"
    );
    let (from_rec, png) = (dir.path().join("rec.json"), dir.path().join("rec.png"));
    run(&[
        "trace",
        &rec.display().to_string(),
        "--out",
        &from_rec.display().to_string(),
        "--png",
        &png.display().to_string(),
    ]);
    trace_check(&from_rec);
    let img = image::open(&png).expect("the PNG decodes");
    assert!(
        img.width() >= 800 && img.height() >= 200,
        "{}x{}",
        img.width(),
        img.height()
    );
}

/// `sketchgrasp launch GRAPH --trace TRACE` in the background; its prefix from the
/// `[launch] iceoryx2 prefix` line.
fn background_launch(graph: &Path, trace: &Path) -> (Child, String) {
    let mut child = Command::new(EXE)
        .args(["launch", &graph.display().to_string(), "--quiet", "--trace"])
        .arg(trace)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn the launcher");
    let (tx, rx) = mpsc::channel();
    forward_lines(child.stderr.take().unwrap(), tx);
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        if let Ok(line) = rx.recv_timeout(Duration::from_secs(1)) {
            if let Some(p) = line.strip_prefix("[launch] iceoryx2 prefix ") {
                return (child, p.trim().to_string());
            }
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    panic!("the launcher never printed its prefix");
}

/// `launch --trace` on the demo's graph, watched by `top --once --json` while it runs; at
/// SIGINT the launcher writes a trace the checker accepts and the run leaves nothing behind.
#[test]
fn top_once_json_sees_every_stage_of_a_launched_graph_and_launch_traces_it() {
    let dir = tempfile::tempdir().unwrap();
    // 3000 frames over 1000 sketches: a new query every 3 frames (the run is stopped long
    // before), so the sketch stages, which run once per query, run every few frames too.
    let mut args = demo_args("3000");
    let cats = ["banana", "cup", "knife", "apple", "mouse"]
        .repeat(200)
        .join(",");
    args.extend(["--categories".into(), cats, "--print-graph".into()]);
    let out = Command::new(EXE).args(&args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bin_dir = Path::new(EXE).parent().unwrap().display().to_string();
    let graph: String = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| match l.starts_with("search_path") {
            true => format!("search_path = [{bin_dir:?}]\n"),
            false => format!("{l}\n"),
        })
        .collect();
    let (graph_file, trace) = (
        dir.path().join("graph.toml"),
        dir.path().join("launch.json"),
    );
    std::fs::write(&graph_file, graph).unwrap();
    let (mut launch, prefix) = background_launch(&graph_file, &trace);
    let dog = Watchdog::arm(launch.id(), WATCHDOG);
    let deadline = Instant::now() + Duration::from_secs(120);
    let snapshot = loop {
        let out = Command::new(EXE)
            .args([
                "top",
                "--prefix",
                &prefix,
                "--once",
                "--json",
                "--listen-s",
                "3",
                "--window-s",
                "3",
            ])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        let snap: Option<serde_json::Value> = out
            .status
            .success()
            .then(|| serde_json::from_str(&text).ok())
            .flatten();
        let complete = snap
            .as_ref()
            .is_some_and(|s| s["stages"].as_object().is_some_and(|m| m.len() == 7));
        if complete {
            break snap.unwrap();
        }
        assert!(
            Instant::now() < deadline,
            "top never saw the whole graph: {text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    let stages = snapshot["stages"].as_object().unwrap();
    for name in [
        "camera",
        "sketch_source",
        "sketch_encoder",
        "image_encoder",
        "grasp_detector",
        "grasp_executor",
        "end_to_end",
    ] {
        let rate = stages[name]["rate_hz"].as_f64().unwrap();
        assert!(rate > 0.0, "{name}: rate {rate} in {snapshot:#}");
        assert!(stages[name]["p50_ms"].as_f64().unwrap() >= 0.0);
    }
    let procs = snapshot["processes"].as_array().unwrap();
    assert!(procs.len() >= 6, "{snapshot:#}");
    assert!(
        procs.iter().all(|p| p["rss_mib"].as_f64().unwrap() > 0.0),
        "{snapshot:#}"
    );
    assert_eq!(
        snapshot["dropped"], 0,
        "lock-step drops nothing: {snapshot:#}"
    );

    // SIGINT stops the graph; the trace is written, and neither top nor the tracer left anything.
    let _ = Command::new("kill")
        .args(["-INT", &launch.id().to_string()])
        .status();
    let status = launch.wait().unwrap();
    assert!(
        !dog.disarm(),
        "watchdog: the launcher did not stop on SIGINT"
    );
    assert!(status.success(), "launch: {status}");
    let checked = trace_check(&trace);
    assert!(checked.contains("sketch-encoder"), "{checked}");
    assert_eq!(run_leftovers(&prefix), Vec::<PathBuf>::new(), "{prefix}");
}
