//! `sketchgrasp demo --replay`: a live demo run recorded with `--record`, replayed through a fresh
//! graph without camera and sketch source, gives every frame's outcome, the same grasps, and
//! leaves no shared memory behind. The tiny fixture architecture with random weights keeps it fast.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use sketchgrasp_e2e::Watchdog;
use sketchgrasp_recording::model::{CameraFrame, Header, SketchQuery};
use sketchgrasp_recording::schemas;
use sketchgrasp_recording::writer::{McapWriter, WriterOptions};
use sketchgrasp_service_runtime::run_leftovers;

const EXE: &str = env!("CARGO_BIN_EXE_sketchgrasp");
const TINY: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/tiny-model.toml"
);
/// Watchdog: a demo run taking longer than this is killed and the test fails.
const WATCHDOG: Duration = Duration::from_secs(300);
const FRAMES: usize = 3;

struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `sketchgrasp demo ARGS` under the watchdog; stdout, and checks it exited 0 and left no
/// file of its run prefix (`sgdemo_PID_`) in shared memory.
fn demo(args: &[&str]) -> String {
    let child = Command::new(EXE)
        .arg("demo")
        .args([
            "--random-weights",
            "1",
            "--model-config",
            TINY,
            "--timeout-s",
            "120",
        ])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sketchgrasp demo");
    let pid = child.id();
    let watchdog = Watchdog::arm(pid, WATCHDOG);
    let out = child.wait_with_output().expect("wait for the demo");
    assert!(!watchdog.disarm(), "watchdog: demo {args:?} hung");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(
        out.status.success(),
        "demo {args:?} failed\n{stdout}\n{stderr}"
    );
    let prefix = format!("sgdemo_{pid}_");
    assert_eq!(run_leftovers(&prefix), Vec::<PathBuf>::new(), "{prefix}");
    stdout
}

fn frames_of(json: &Path) -> Vec<serde_json::Value> {
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    doc["frames"].as_array().unwrap().clone()
}

#[test]
fn demo_replays_a_recorded_run_with_the_same_grasps() {
    let dir = TempDir(std::env::temp_dir().join(format!("sgcli-demo-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0).unwrap();
    let p = |name: &str| dir.0.join(name).to_str().unwrap().to_string();
    let (rec, live, again, two) = (
        p("live.mcap"),
        p("live.json"),
        p("replay.json"),
        p("two.json"),
    );

    let out = demo(&[
        "--frames",
        &FRAMES.to_string(),
        "--categories",
        "banana",
        "--record",
        &rec,
        "--json",
        &live,
    ]);
    assert!(
        out.contains(&format!(": {FRAMES} frames,"))
            && out.contains(&format!(", {FRAMES} detections")),
        "{out}"
    );

    let out = demo(&["--replay", &rec, "--json", &again]);
    let lines = out.lines().filter(|l| l.starts_with("frame ")).count();
    assert_eq!(lines, FRAMES, "{out}");
    assert!(out.contains("hit rate: "), "{out}");
    assert!(out.contains("end_to_end"), "{out}");
    let (want, got) = (frames_of(Path::new(&live)), frames_of(Path::new(&again)));
    assert_eq!(got.len(), FRAMES);
    // Same frames, same query, same weights: downstream cannot tell replay from live.
    assert_eq!(got, want, "replayed grasps differ from the live run");

    // --frames below the recording's count replays only the first frames.
    demo(&["--replay", &rec, "--frames", "2", "--json", &two]);
    assert_eq!(frames_of(Path::new(&two)), want[..2].to_vec());
}

/// Frames from outside the synthetic world (here: an "image folder" source) have no ground truth:
/// the demo still shows each frame's grasp and says why there is no hit rate.
#[test]
fn demo_replay_of_frames_without_ground_truth_shows_grasps_and_no_hit_rate() {
    let dir = TempDir(std::env::temp_dir().join(format!("sgcli-demo-nogt-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0).unwrap();
    let path = dir.0.join("folder.mcap");
    let mut w = McapWriter::create(&path, WriterOptions::default()).unwrap();
    let query = SketchQuery {
        header: Header {
            query_id: 1,
            category: "banana".into(),
            ..Default::default()
        },
        strokes: vec![vec![
            [10.0, 40.0],
            [40.0, 20.0],
            [80.0, 25.0],
            [110.0, 50.0],
        ]],
        word: Some("banana".into()),
    };
    w.write(&schemas::encode_query(&query), 1_000, 1_000)
        .unwrap();
    let (width, height) = (160u32, 128u32);
    for seq in 0..2u64 {
        let mut h = Header {
            seq,
            query_id: 1,
            capture_time_unix_ns: 2_000 + seq,
            ..Default::default()
        };
        h.frame.width = width;
        h.frame.height = height;
        h.frame.has_depth = 1;
        h.frame.source = 2; // an image folder: no scene to judge against
        h.frame.intrinsics.fx = 150.0;
        h.frame.intrinsics.fy = 150.0;
        h.frame.intrinsics.cx = 80.0;
        h.frame.intrinsics.cy = 64.0;
        let n = (width * height) as usize;
        let f = CameraFrame {
            header: h,
            rgb: (0..3 * n).map(|i| (i * 7 % 251) as u8).collect(),
            depth_mm: vec![600; n],
        };
        for part in schemas::encode_frame(&f) {
            w.write(&part, 2_000 + seq, 2_000 + seq).unwrap();
        }
    }
    w.finish().unwrap();
    let out = demo(&["--replay", path.to_str().unwrap()]);
    assert_eq!(
        out.lines().filter(|l| l.starts_with("frame ")).count(),
        2,
        "{out}"
    );
    assert!(out.contains("hit rate: n/a"), "{out}");
}
