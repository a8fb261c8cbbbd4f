//! `sketchgrasp info`, `replay` and `demo --replay` on damaged or foreign recordings: each case
//! gets a clear message and the right exit status (the library-level cases are in
//! `recording/tests/files.rs`; this checks what the user sees).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use sketchgrasp_recording::model::{CameraFrame, Header, SketchQuery};
use sketchgrasp_recording::schemas;
use sketchgrasp_recording::writer::{McapWriter, WriterOptions};
use sketchgrasp_service_runtime::run_leftovers;

const EXE: &str = env!("CARGO_BIN_EXE_sketchgrasp");
const FRAMES: u64 = 30;

/// A per-test directory, removed when dropped (no tempfile dependency in this crate).
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("sgcli-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn frame(seq: u64) -> CameraFrame {
    let (w, h) = (64u32, 48u32);
    let mut header = Header {
        seq,
        capture_time_unix_ns: 1_000_000 + seq * 1_000,
        ..Default::default()
    };
    header.frame.width = w;
    header.frame.height = h;
    header.frame.has_depth = 1;
    // Noise, so chunks stay large after compression and a cut lands inside the data.
    let mut x = seq.wrapping_mul(6364136223846793005).wrapping_add(1);
    let mut next = || {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (x >> 33) as u8
    };
    let n = (w * h) as usize;
    CameraFrame {
        header,
        rgb: (0..3 * n).map(|_| next()).collect(),
        depth_mm: (0..n).map(|_| 500 + next() as u16).collect(),
    }
}

/// A query and FRAMES frames; `finish: false` leaves the `.mcap.active` of a killed recorder.
fn write(path: &Path, finish: bool) -> PathBuf {
    let mut w = McapWriter::create(
        path,
        WriterOptions {
            chunk_size: 16 * 1024,
            ..Default::default()
        },
    )
    .unwrap();
    let query = SketchQuery {
        header: Header::default(),
        strokes: vec![vec![[0.0, 0.0], [9.0, 4.0]]],
        word: Some("banana".into()),
    };
    w.write(&schemas::encode_query(&query), 1_000_000, 1_000_000)
        .unwrap();
    for seq in 0..FRAMES {
        let f = frame(seq);
        for part in schemas::encode_frame(&f) {
            let t = f.header.capture_time_unix_ns;
            w.write(&part, t, t).unwrap();
        }
    }
    if finish {
        w.finish().unwrap();
        path.to_path_buf()
    } else {
        w.flush().unwrap();
        w.abandon().unwrap()
    }
}

fn sketchgrasp(args: &[&str]) -> (bool, String, String) {
    let Output {
        status,
        stdout,
        stderr,
    } = Command::new(EXE)
        .args(args)
        .output()
        .expect("run sketchgrasp");
    (
        status.success(),
        String::from_utf8_lossy(&stdout).into_owned(),
        String::from_utf8_lossy(&stderr).into_owned(),
    )
}

/// `sketchgrasp demo --replay FILE` with random weights.
fn demo_replay(file: &Path) -> (bool, String, String) {
    sketchgrasp(&[
        "demo",
        "--replay",
        file.to_str().unwrap(),
        "--random-weights",
        "1",
    ])
}

/// `sketchgrasp replay` into a prefix no pipeline listens on; the prefix is cleaned afterwards.
fn replay(file: &Path, extra: &[&str], tag: &str) -> (bool, String, String) {
    let prefix = format!("sgcli_{tag}_{}_", std::process::id());
    let f = file.to_str().unwrap();
    let mut args = vec!["replay", f, "--prefix", &prefix, "--rate", "1000"];
    args.extend(extra);
    let out = sketchgrasp(&args);
    // `replay` is the run's only process: it leaves nothing behind by itself.
    assert_eq!(run_leftovers(&prefix), Vec::<PathBuf>::new());
    out
}

#[test]
fn a_flipped_byte_loses_one_chunk_which_info_and_replay_name() {
    let dir = TempDir::new("flip");
    let full = write(&dir.path().join("full.mcap"), true);
    let mut bytes = std::fs::read(&full).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    let flipped = dir.path().join("flipped.mcap");
    std::fs::write(&flipped, &bytes).unwrap();

    let (ok, out, err) = sketchgrasp(&["info", flipped.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("damaged") && out.contains("bytes "), "{out}");

    let (ok, out, err) = replay(&flipped, &[], "flip");
    assert!(ok, "{err}");
    assert!(err.contains("damaged range(s) skipped"), "{err}");
    let frames: u64 = out
        .split_whitespace()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame count in {out:?}"));
    // One chunk lost, the frames after it replayed.
    assert!(frames > FRAMES / 2 && frames < FRAMES, "{out}");
}

#[test]
fn a_truncated_file_is_summarised_and_replayed_up_to_the_cut_with_a_warning() {
    let dir = TempDir::new("trunc");
    let full = write(&dir.path().join("full.mcap"), true);
    let bytes = std::fs::read(&full).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();

    let (ok, out, err) = sketchgrasp(&["info", cut.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("truncated"), "{out}");

    let (ok, out, err) = replay(&cut, &[], "trunc");
    assert!(ok, "{err}");
    assert!(
        err.contains("warning:") && err.contains("is truncated"),
        "{err}"
    );
    let frames: u64 = out
        .split_whitespace()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame count in {out:?}"));
    assert!(frames > 0 && frames < FRAMES, "{out}");
}

#[test]
fn a_file_without_summary_is_recovered_and_says_so() {
    let dir = TempDir::new("nosum");
    let active = write(&dir.path().join("killed.mcap"), false);
    let (ok, out, err) = sketchgrasp(&["info", active.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("no summary"), "{out}");

    let (ok, out, err) = replay(&active, &[], "nosum");
    assert!(ok, "{err}");
    assert!(err.contains("no summary"), "{err}");
    assert!(out.contains(&format!("replayed {FRAMES} frames")), "{out}");
}

#[test]
fn a_file_of_another_profile_is_refused_by_replay_and_described_by_info() {
    let dir = TempDir::new("prof");
    let ours = write(&dir.path().join("ours.mcap"), true);
    // Same length as "sketchgrasp", so every offset in the file stays valid.
    let mut bytes = std::fs::read(&ours).unwrap();
    let at = bytes
        .windows(11)
        .position(|w| w == b"sketchgrasp")
        .expect("the profile in the header");
    bytes[at..at + 11].copy_from_slice(b"other-robot");
    let other = dir.path().join("other.mcap");
    std::fs::write(&other, &bytes).unwrap();

    let (ok, out, err) = sketchgrasp(&["info", other.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("replay refuses it"), "{out}");

    let (ok, _, err) = replay(&other, &[], "prof");
    assert!(!ok);
    assert!(
        err.contains("profile \"other-robot\", not a sketchgrasp recording"),
        "{err}"
    );
    let (ok, _, err) = demo_replay(&other);
    assert!(!ok);
    assert!(err.contains("not a sketchgrasp recording"), "{err}");
}

#[test]
fn an_unknown_topic_is_named_with_what_the_file_has() {
    let dir = TempDir::new("topic");
    let file = write(&dir.path().join("run.mcap"), true);
    let (ok, _, err) = replay(&file, &["--topics", "grasp/detections"], "topic");
    assert!(!ok);
    assert!(
        err.contains("unknown topic \"grasp/detections\"") && err.contains("/camera/frame/color"),
        "{err}"
    );
}

#[test]
fn demo_replay_of_a_file_without_frames_says_what_is_missing() {
    let dir = TempDir::new("noframes");
    let path = dir.path().join("queries.mcap");
    let mut w = McapWriter::create(&path, WriterOptions::default()).unwrap();
    let query = SketchQuery {
        header: Header::default(),
        strokes: vec![vec![[0.0, 0.0], [9.0, 4.0]]],
        word: None,
    };
    w.write(&schemas::encode_query(&query), 1, 1).unwrap();
    w.finish().unwrap();
    let (ok, _, err) = demo_replay(&path);
    assert!(!ok);
    assert!(err.contains("no camera frames"), "{err}");
}

#[test]
fn a_missing_file_is_named_once_with_its_reason() {
    let missing = std::env::temp_dir().join(format!("sgcli-missing-{}.mcap", std::process::id()));
    for cmd in [
        &["info"][..],
        &["demo", "--random-weights", "1", "--replay"][..],
    ] {
        let mut args = cmd.to_vec();
        args.push(missing.to_str().unwrap());
        let (ok, _, err) = sketchgrasp(&args);
        assert!(!ok);
        assert!(err.contains("cannot open"), "{err}");
        assert_eq!(err.matches("No such file").count(), 1, "{err}");
    }
}
