//! Determinism: a live run recorded by the real recorder, replayed at max speed into a fresh
//! pipeline under a second recorder, gives the same detections for every frame, bit for bit.
//!
//! The recorder runs as its own process (it stops on SIGINT, which must not reach this test):
//! this test binary re-runs itself with `RECORDER_ENV` set, and `recorder_child` becomes it.

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::time::Duration;

use clap::Parser;
use sketchgrasp_ipc_types::{names, GraspOutcome};
use sketchgrasp_recorder::replayer::{ReplayOptions, Replayer};
use sketchgrasp_recording::reader::Recording;
use sketchgrasp_recording::{replay, schemas};
use sketchgrasp_service_runtime::{remove_run_leftovers, run_leftovers, Flow, Runtime, Wake};

const NODE: &str = env!("CARGO_BIN_EXE_sketchgrasp-e2e-node");
const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/tiny-model.toml");
/// Watchdog: the test fails when an awaited event does not come for this long.
const WATCHDOG: Duration = Duration::from_secs(120);
const FRAMES: u64 = 3;
/// `PREFIX OUT` for the re-run of this binary that acts as the recorder.
const RECORDER_ENV: &str = "SKETCHGRASP_E2E_RECORDER";
const RECORDED: &str = "camera/frame,sketch/query,grasp/detections";

/// The recorder process: a no-op unless this binary was re-run by `spawn_recorder`.
#[test]
fn recorder_child() {
    let Ok(spec) = std::env::var(RECORDER_ENV) else {
        return;
    };
    let (prefix, out) = spec.split_once(' ').expect("RECORDER_ENV is `PREFIX OUT`");
    let args = sketchgrasp_recorder::Args::try_parse_from([
        "sketchgrasp-recorder",
        "--prefix",
        prefix,
        "--out",
        out,
        "--topics",
        RECORDED,
    ])
    .expect("recorder arguments");
    sketchgrasp_recorder::run(&args).expect("the recorder finishes its file");
}

/// One run's processes; stderr/stdout lines go to one channel, so the test waits on readiness.
struct Graph {
    children: Vec<(String, Child)>,
    lines: Sender<String>,
}

impl Graph {
    fn watch(&self, out: impl std::io::Read + Send + 'static) {
        let tx = self.lines.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                eprintln!("{line}");
                let _ = tx.send(line);
            }
        });
    }

    fn spawn(&mut self, service: &str, prefix: &str, args: &[&str]) {
        let mut child = Command::new(NODE)
            .arg(service)
            .args(["--prefix", prefix])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn a service");
        self.watch(child.stderr.take().expect("piped"));
        self.children.push((service.to_string(), child));
    }

    fn spawn_recorder(&mut self, prefix: &str, out: &Path) {
        let me = std::env::current_exe().expect("this test binary");
        let mut child = Command::new(me)
            .args(["--exact", "recorder_child", "--nocapture"])
            .env(RECORDER_ENV, format!("{prefix} {}", out.display()))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn the recorder");
        self.watch(child.stdout.take().expect("piped"));
        self.watch(child.stderr.take().expect("piped"));
        self.children.push(("recorder".to_string(), child));
    }

    /// SIGINT to each process, waiting for each; the recorder goes last, so it stops after every
    /// stage has published its last message.
    fn shutdown(mut self) {
        let mut order: Vec<_> = self.children.drain(..).collect();
        order.sort_by_key(|(name, _)| name == "recorder");
        for (name, c) in order {
            // SAFETY: kill(2) with a pid we spawned and still own (not yet waited on).
            unsafe { libc::kill(c.id() as i32, libc::SIGINT) };
            let out = c.wait_with_output().expect("wait for a process");
            assert!(
                out.status.success(),
                "{name} did not exit cleanly on SIGINT"
            );
        }
    }
}

impl Drop for Graph {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn wait_ready(rx: &Receiver<String>, count: usize) {
    let mut ready = 0;
    while ready < count {
        let line = rx
            .recv_timeout(WATCHDOG)
            .expect("watchdog: processes did not become ready");
        ready += (line.contains(" ready") || line.starts_with("[recorder] recording")) as usize;
    }
}

fn model_args() -> Vec<&'static str> {
    vec!["--random-weights", "1", "--model-config", TINY]
}

/// The model stages; they print "ready" once their ports exist.
fn spawn_models(g: &mut Graph, prefix: &str) {
    let mut ie = model_args();
    ie.extend(["--max-width", "160", "--max-height", "128"]);
    g.spawn("sketch-encoder", prefix, &model_args());
    g.spawn("image-encoder", prefix, &ie);
    g.spawn("grasp-detector", prefix, &model_args());
}

/// Per frame seq: query id, category and each grasp's f32 fields as bits.
type Dets = BTreeMap<u64, (u64, String, Vec<[u32; 6]>)>;

fn detections(path: &Path) -> Dets {
    let rec = Recording::open(path).expect("open a recording");
    let mut out = Dets::new();
    for m in rec.messages().expect("read messages") {
        let m = m.expect("an intact recording");
        if m.channel.topic != schemas::TOPIC_DETECTIONS {
            continue;
        }
        let d = schemas::decode_detections(&m.data).expect("decode detections");
        let grasps = d
            .grasps
            .iter()
            .map(|g| [g.x, g.y, g.w, g.h, g.theta_deg, g.score].map(f32::to_bits))
            .collect();
        let prev = out.insert(d.header.seq, (d.header.query_id, d.header.category, grasps));
        assert!(prev.is_none(), "frame {} detected twice", d.header.seq);
    }
    out
}

fn live_run(prefix: &str, out: &Path) {
    let rt = Runtime::new(prefix, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let (tx, rx) = channel();
    let mut g = Graph {
        children: vec![],
        lines: tx,
    };
    g.spawn(
        "camera",
        prefix,
        &["--width", "160", "--height", "128", "--lockstep"],
    );
    spawn_models(&mut g, prefix);
    g.spawn("grasp-executor", prefix, &[]);
    g.spawn_recorder(prefix, out);
    // Frame 0 is triggered only once every stage and the recorder have their ports.
    wait_ready(&rx, 6);
    g.spawn(
        "sketch-source",
        prefix,
        &[
            "--sketch",
            "builtin:banana",
            "--lockstep",
            "--frames",
            &FRAMES.to_string(),
        ],
    );
    let mut seen = std::collections::BTreeSet::new();
    let mut timed_out = false;
    rt.run(&[outcomes.wait_with_deadline(WATCHDOG)], None, |w| {
        match w {
            Wake::Input(_) => {
                while let Ok(Some(s)) = outcomes.subscriber.receive() {
                    seen.insert(s.user_header().seq);
                }
            }
            Wake::Deadline(_) => {
                timed_out = true;
                return Flow::Stop;
            }
            _ => {}
        }
        if seen.len() as u64 >= FRAMES {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })
    .unwrap();
    assert!(!timed_out, "watchdog: outcomes so far {seen:?}");
    drop(outcomes);
    drop(rt);
    g.shutdown();
}

fn replay_run(prefix: &str, recording: &Path, out: &Path) -> u64 {
    let rec = Recording::open(recording).expect("open the live recording");
    let loaded = replay::load(&rec, &replay::Selection::default()).expect("load for replay");
    assert!(loaded.warning.is_none(), "{:?}", loaded.warning);
    let frames = loaded
        .items
        .iter()
        .filter(|t| matches!(t.item, replay::Item::Frame(_)))
        .count() as u64;
    // The detections subscriber exists before any stage can publish.
    let replayer = Replayer::new(prefix, &loaded.items, true).expect("replay ports");
    let (tx, rx) = channel();
    let mut g = Graph {
        children: vec![],
        lines: tx,
    };
    spawn_models(&mut g, prefix);
    g.spawn_recorder(prefix, out);
    wait_ready(&rx, 4);
    let stats = replayer
        .run(
            &loaded.items,
            &ReplayOptions {
                max_speed: true,
                ack_timeout: WATCHDOG,
                ..Default::default()
            },
        )
        .expect("max-speed replay gets every frame's detections");
    assert_eq!(stats.frames, frames);
    assert!(!stats.interrupted);
    drop(replayer);
    g.shutdown();
    frames
}

/// Removes a run's iceoryx2 files when the test ends, passed or failed (its processes are gone
/// by then: each `Graph` kills and reaps its own when dropped).
struct Leftovers(String);

impl Drop for Leftovers {
    fn drop(&mut self) {
        let _ = remove_run_leftovers(&self.0);
    }
}

#[test]
fn replay_reproduces_the_recorded_detections_bit_for_bit() {
    let pid = std::process::id();
    let live = format!("sge2e_rdlive_{pid}_");
    let again = format!("sge2e_rdrepl_{pid}_");
    let _cleanup = [Leftovers(live.clone()), Leftovers(again.clone())];
    let dir = tempfile::tempdir().unwrap();
    let (first, second) = (dir.path().join("live.mcap"), dir.path().join("replay.mcap"));

    live_run(&live, &first);
    let frames = replay_run(&again, &first, &second);
    assert!(frames > 0, "the live recording has no frames");
    assert_eq!(frames, FRAMES, "the live recording holds every frame");

    let (want, got) = (detections(&first), detections(&second));
    assert_eq!(
        want.len() as u64,
        frames,
        "detections recorded live: {want:?}"
    );
    assert!(
        want.values().any(|(_, _, g)| !g.is_empty()),
        "no grasps at all: nothing to compare"
    );
    assert_eq!(got, want, "replayed detections differ from the recording");

    for p in [&live, &again] {
        remove_run_leftovers(p).unwrap();
        assert_eq!(run_leftovers(p), Vec::<PathBuf>::new());
    }
}
