//! The real recorder binary on a private iceoryx2 prefix: it records what a publisher sends, and
//! SIGINT (Ctrl-C) finishes the file with its summary.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use sketchgrasp_ipc_types::{self as ipc, names};
use sketchgrasp_recording::convert;
use sketchgrasp_recording::reader::{Health, Recording};
use sketchgrasp_recording::schemas::*;
use sketchgrasp_service_runtime::Runtime;

#[path = "../../../recording/tests/common/frames.rs"]
mod frames;
use frames::FrameAssembler;

const WATCHDOG: Duration = Duration::from_secs(120);

fn header(seq: u64) -> ipc::Header {
    let mut h = ipc::Header {
        seq,
        query_id: 1,
        capture_time_unix_ns: 1_760_000_000_000_000_000 + seq * 100_000_000,
        ..Default::default()
    };
    h.frame = ipc::FrameMeta {
        width: 8,
        height: 4,
        intrinsics: ipc::Intrinsics {
            fx: 6.0,
            fy: 6.0,
            cx: 4.0,
            cy: 2.0,
        },
        source: ipc::frame_source::SYNTHETIC,
        has_depth: 1,
        scene_seed: seq,
        scene_width: 8,
        scene_height: 4,
    };
    h.stamp_mut(ipc::Stage::Camera).published_ns = 1000 + seq;
    h
}

fn frame_payload(seq: u64) -> Vec<u8> {
    (0..ipc::frame_len(8, 4))
        .map(|i| (i as u64 * 7 + seq * 13) as u8)
        .collect()
}

#[test]
fn records_until_sigint_and_finishes_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec.mcap");
    let prefix = format!("sgrec{}_", std::process::id());
    let mut child = Command::new(env!("CARGO_BIN_EXE_sketchgrasp-recorder"))
        .args(["--prefix", &prefix, "--out"])
        .arg(&out)
        .args(["--topics", "camera/frame,sketch/query,grasp/command"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let ready = rx
        .recv_timeout(WATCHDOG)
        .expect("recorder never became ready");
    assert!(
        ready.contains("recording camera/frame, sketch/query, grasp/command"),
        "{ready}"
    );

    let rt = Runtime::new(&prefix, "test_publisher").unwrap();
    let frames = rt
        .slice_output::<u8>(names::CAMERA_FRAME, ipc::frame_len(8, 4))
        .unwrap();
    let queries = rt.output::<ipc::SketchQuery>(names::SKETCH_QUERY).unwrap();
    let commands = rt
        .output::<ipc::GraspCommand>(names::GRASP_COMMAND)
        .unwrap();

    let strokes: [&[[f32; 2]]; 1] = [&[[1.0, 2.0], [3.5, 4.25]]];
    let query =
        ipc::SketchQuery::from_strokes(1, ipc::Category::new("cup").unwrap(), strokes).unwrap();
    let mut s = queries.publisher.loan_uninit().unwrap();
    *s.user_header_mut() = header(0);
    s.write_payload(query).send().unwrap();
    queries.notify().unwrap();
    // Two frames fit the recorder's buffer, so none can be overwritten before it drains.
    for seq in 0..2 {
        let mut s = frames
            .publisher
            .loan_slice_uninit(ipc::frame_len(8, 4))
            .unwrap();
        *s.user_header_mut() = header(seq);
        s.write_from_slice(&frame_payload(seq)).send().unwrap();
        frames.notify().unwrap();
    }
    // Commands never drop: the publisher would block rather than overwrite.
    for k in 0..5 {
        let cmd = ipc::GraspCommand {
            valid: 1,
            width_m: 0.01 * k as f64,
            ..Default::default()
        };
        let mut s = commands.publisher.loan_uninit().unwrap();
        *s.user_header_mut() = header(k);
        s.write_payload(cmd).send().unwrap();
        commands.notify().unwrap();
    }
    // Give the recorder its samples before asking it to stop: wait until the file holds them (a
    // condition with a watchdog, not a fixed sleep). The recorder flushes a chunk every second.
    let active = sketchgrasp_recording::writer::active_path(&out);
    let deadline = std::time::Instant::now() + WATCHDOG;
    loop {
        let n = Recording::open(&active).map_or(0, |r| r.info().message_count);
        if n >= 1 + 1 + 2 * 4 + 5 {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "recorder holds {n} messages"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // SAFETY: kill only sends a signal to the child we spawned.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");
    assert!(!active.exists());

    let rec = Recording::open(&out).unwrap();
    assert_eq!(rec.health(), &Health::Complete);
    let info = rec.info();
    let count = |t: &str| {
        info.topics
            .iter()
            .find(|x| x.topic == t)
            .map_or(0, |x| x.count)
    };
    assert_eq!(count(TOPIC_COLOR), 2);
    assert_eq!(count(TOPIC_SKETCH_QUERY), 1);
    assert_eq!(count(TOPIC_COMMAND), 5);
    assert_eq!(count(TOPIC_LOG), 2, "start and stop lines");
    assert_eq!(count(TOPIC_ANNOTATIONS), 0, "detections were not selected");

    // What was recorded is exactly what was sent.
    let mut assembler = FrameAssembler::default();
    let mut frames_seen = 0;
    for m in rec.messages().unwrap() {
        let m = m.unwrap();
        if let Some(f) = assembler.push(&m.channel.topic, &m.data) {
            let seq = f.header.seq;
            let mut payload = vec![0u8; convert::frame_payload_len(&f)];
            let h = convert::frame_to_ipc(&f, &mut payload).unwrap();
            assert_eq!((h, payload), (header(seq), frame_payload(seq)));
            frames_seen += 1;
        } else if m.channel.topic == TOPIC_SKETCH_QUERY {
            let (h, q) = convert::query_to_ipc(&decode_query(&m.data).unwrap()).unwrap();
            assert_eq!((h, q), (header(0), query));
        }
    }
    assert_eq!(frames_seen, 2);
}

#[test]
fn unknown_service_names_are_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_sketchgrasp-recorder"))
        .args(["--prefix", "sgrec_unknown_", "--out"])
        .arg(dir.path().join("x.mcap"))
        .args(["--topics", "camera/frame,grasp/detection"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown service \"grasp/detection\""), "{err}");
    assert!(!dir.path().join("x.mcap.active").exists());
}
