//! Per-stage latency profiling on the real process graph (the tiny fixture architecture with random
//! weights, debug build): `demo --trace` and `trace RECORDING.mcap` write Chrome traces that an
//! independent parser (Python's json, `scripts/trace_check.py`) accepts — at least five named
//! processes with their real pids, every frame slice inside its frame's camera → executor span,
//! every flow started and ended, per-track time order, CPU% and RSS counters — and
//! `top --once --json` attached to a running graph sees every stage at a rate above zero.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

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

/// Kills `child` if it outlives the watchdog; returns whether it had to.
fn watchdog(pid: u32) -> (mpsc::Sender<()>, std::thread::JoinHandle<bool>) {
    let (done, wait) = mpsc::channel::<()>();
    let t = std::thread::spawn(move || {
        let fired = wait.recv_timeout(WATCHDOG) == Err(mpsc::RecvTimeoutError::Timeout);
        if fired {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
        }
        fired
    });
    (done, t)
}

fn run(args: &[&str]) -> String {
    let child = Command::new(EXE)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sketchgrasp");
    let (done, dog) = watchdog(child.id());
    let out = child.wait_with_output().unwrap();
    drop(done);
    assert!(!dog.join().unwrap(), "watchdog: {args:?} hung");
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

/// `sketchgrasp demo` in the background; its prefix from the `[demo] iceoryx2 prefix` line.
fn background_demo(args: &[String]) -> (Child, String) {
    let mut child = Command::new(EXE)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn the demo");
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            eprintln!("{line}");
            let _ = tx.send(line);
        }
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        if let Ok(line) = rx.recv_timeout(Duration::from_secs(1)) {
            if let Some(p) = line.strip_prefix("[demo] iceoryx2 prefix ") {
                return (child, p.trim().to_string());
            }
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    panic!("the demo never printed its prefix");
}

#[test]
fn top_once_json_sees_every_stage_of_a_running_graph() {
    // Many short queries: the sketch stages run once per query, so they too run every few frames.
    // 3000 frames over 1000 sketches: a new query every 3 frames (the run is stopped long before).
    let mut args = demo_args("3000");
    let cats = ["banana", "cup", "knife", "apple", "mouse"]
        .repeat(200)
        .join(",");
    args.extend(["--categories".into(), cats]);
    let (mut demo, prefix) = background_demo(&args);
    let (done, dog) = watchdog(demo.id());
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

    // SIGINT ends the demo cleanly, top having left nothing of its own behind.
    let _ = Command::new("kill")
        .args(["-INT", &demo.id().to_string()])
        .status();
    let status = demo.wait().unwrap();
    drop(done);
    assert!(
        !dog.join().unwrap(),
        "watchdog: the demo did not stop on SIGINT"
    );
    let _ = status; // an interrupted demo may report the frames it did not run
    assert_eq!(run_leftovers(&prefix), Vec::<PathBuf>::new(), "{prefix}");
}
