//! Replay into a private prefix: a subscriber sees exactly the recorded headers and bytes, and
//! `max_speed` waits for each frame's detections (here the test plays the detector).

use std::time::{Duration, Instant};

use sketchgrasp_ipc_types::{self as ipc, names};
use sketchgrasp_recorder::replayer::{ReplayOptions, Replayer};
use sketchgrasp_recording::convert;
use sketchgrasp_recording::model::{CameraFrame, Header, SketchQuery};
use sketchgrasp_recording::reader::Recording;
use sketchgrasp_recording::replay;
use sketchgrasp_recording::schemas;
use sketchgrasp_recording::writer::{McapWriter, WriterOptions};
use sketchgrasp_service_runtime::Runtime;

const WATCHDOG: Duration = Duration::from_secs(120);
const FRAMES: u64 = 6;

fn frame(seq: u64) -> CameraFrame {
    let mut header = Header {
        seq,
        query_id: 1,
        capture_time_unix_ns: 1_760_000_000_000_000_000 + seq * 50_000_000,
        stamps: vec![],
        category: "cup".into(),
        ..Default::default()
    };
    header.frame.width = 8;
    header.frame.height = 4;
    header.frame.intrinsics.fx = 6.5;
    header.frame.source = ipc::frame_source::SYNTHETIC;
    header.frame.scene_seed = 100 + seq;
    CameraFrame {
        header,
        rgb: (0..96).map(|i| (i as u64 * 3 + seq) as u8).collect(),
        depth_mm: (0..32).map(|i| 500 + i as u16 + seq as u16).collect(),
    }
}

fn query() -> SketchQuery {
    SketchQuery {
        header: Header {
            query_id: 1,
            category: "cup".into(),
            ..Default::default()
        },
        strokes: vec![vec![[1.0, 2.0], [3.0, 4.5]]],
        word: Some("cup".into()),
    }
}

fn write_recording(path: &std::path::Path) {
    let mut w = McapWriter::create(path, WriterOptions::default()).unwrap();
    w.write(&schemas::encode_query(&query()), 1, 1).unwrap();
    for seq in 0..FRAMES {
        for p in schemas::encode_frame(&frame(seq)) {
            w.write(&p, 10 + seq * 50_000_000, 0).unwrap();
        }
    }
    w.finish().unwrap();
}

/// Plays the pipeline: receives what replay sends, acknowledges each frame with detections.
type Received = (Vec<(ipc::Header, Vec<u8>)>, Vec<ipc::SketchQuery>);

fn serve(prefix: &str, want_frames: u64, ready: std::sync::mpsc::Sender<()>) -> Received {
    let rt = Runtime::new(prefix, "fake_pipeline").unwrap();
    let frames = rt.slice_input::<u8>(names::CAMERA_FRAME).unwrap();
    let queries = rt.input::<ipc::SketchQuery>(names::SKETCH_QUERY).unwrap();
    let dets = rt
        .output::<ipc::GraspDetections>(names::GRASP_DETECTIONS)
        .unwrap();
    ready.send(()).unwrap();
    let (mut got, mut qs) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + WATCHDOG;
    while (got.len() as u64) < want_frames {
        assert!(
            Instant::now() < deadline,
            "only {} frames arrived",
            got.len()
        );
        frames
            .listener
            .timed_wait(|_| {}, Duration::from_millis(100))
            .unwrap();
        while let Some(q) = queries.subscriber.receive().unwrap() {
            qs.push(*q.payload());
        }
        while let Some(s) = frames.subscriber.receive().unwrap() {
            got.push((*s.user_header(), s.payload().to_vec()));
            let mut d = dets.publisher.loan_uninit().unwrap();
            *d.user_header_mut() = *s.user_header();
            d.write_payload(ipc::GraspDetections::default())
                .send()
                .unwrap();
            dets.notify().unwrap();
        }
    }
    (got, qs)
}

#[test]
fn max_speed_replay_delivers_every_frame_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    write_recording(&path);
    let prefix = format!("sgrep{}_", std::process::id());

    let rec = Recording::open(&path).unwrap();
    let loaded = replay::load(&rec, &replay::Selection::default()).unwrap();
    assert!(loaded.warning.is_none());
    let items = loaded.items.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let p = prefix.clone();
    // Ports are not Send: the fake pipeline lives entirely on its thread, and says when its
    // subscribers exist.
    let server = std::thread::spawn(move || serve(&p, FRAMES, ready_tx));
    ready_rx.recv_timeout(WATCHDOG).unwrap();
    let replayer = Replayer::new(&prefix, &items, true).unwrap();
    let stats = replayer
        .run(
            &items,
            &ReplayOptions {
                max_speed: true,
                ack_timeout: WATCHDOG,
                ..Default::default()
            },
        )
        .unwrap();
    let (got, qs) = server.join().unwrap();
    assert_eq!((stats.frames, stats.queries), (FRAMES, 1));
    assert_eq!(got.len() as u64, FRAMES, "max speed never drops");
    for (seq, (h, payload)) in got.iter().enumerate() {
        let f = frame(seq as u64);
        let mut want = vec![0u8; convert::frame_payload_len(&f)];
        let want_h = convert::frame_to_ipc(&f, &mut want).unwrap();
        assert_eq!((h, payload), (&want_h, &want));
    }
    assert_eq!(qs, vec![convert::query_to_ipc(&query()).unwrap().1]);
}

#[test]
fn a_truncated_recording_replays_its_readable_part_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    let mut w = McapWriter::create(
        &path,
        WriterOptions {
            chunk_size: 256,
            ..Default::default()
        },
    )
    .unwrap();
    w.write(&schemas::encode_query(&query()), 1, 1).unwrap();
    for seq in 0..FRAMES {
        for p in schemas::encode_frame(&frame(seq)) {
            w.write(&p, 10 + seq, 0).unwrap();
        }
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let rec = Recording::open(&cut).unwrap();
    let loaded = replay::load(&rec, &replay::Selection::default()).unwrap();
    let w = loaded.warning.expect("a warning about the truncation");
    assert!(w.contains("truncated"), "{w}");
    let frames = loaded
        .items
        .iter()
        .filter(|t| matches!(t.item, replay::Item::Frame(_)))
        .count() as u64;
    assert!(frames > 0 && frames < FRAMES, "{frames}");
}
