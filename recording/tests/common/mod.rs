//! Synthetic streams the recording tests write: small frames that change with their sequence
//! number, one query, detections after each frame, at a fixed clock.
#![allow(dead_code)]

pub mod frames;

use std::path::Path;

use sketchgrasp_recording::model::*;
use sketchgrasp_recording::schemas::*;
use sketchgrasp_recording::writer::{McapWriter, WriterOptions};

pub const T0: u64 = 1_760_000_000_000_000_000;
pub const FRAME_NS: u64 = 33_333_333;

pub fn header(seq: u64) -> Header {
    Header {
        seq,
        query_id: 1,
        capture_time_unix_ns: T0 + seq * FRAME_NS,
        stamps: vec![StageStamp {
            stage: "camera".into(),
            received_ns: 5 + seq,
            computed_ns: 6 + seq,
            published_ns: 7 + seq,
        }],
        frame: FrameMeta {
            width: 64,
            height: 48,
            intrinsics: Intrinsics {
                fx: 61.5,
                fy: 61.5,
                cx: 32.0,
                cy: 24.0,
            },
            source: 1,
            has_depth: 1,
            scene_seed: seq,
            scene_width: 64,
            scene_height: 48,
        },
        tensor: TensorMeta::default(),
        category: "banana".into(),
    }
}

/// A small frame whose pixels change with `seq` and are not trivially compressible.
pub fn frame(seq: u64) -> CameraFrame {
    let (w, h) = (64u32, 48u32);
    let mut state = seq.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    CameraFrame {
        header: header(seq),
        rgb: (0..w * h * 3).map(|_| next() as u8).collect(),
        depth_mm: (0..w * h).map(|_| 600 + (next() % 200) as u16).collect(),
    }
}

pub fn query() -> SketchQuery {
    SketchQuery {
        header: header(0),
        strokes: vec![vec![[1.5, 2.25], [100.0, 3.0]], vec![[7.0, 8.0]]],
        word: Some("banana".into()),
    }
}

pub fn detections(seq: u64) -> Detections {
    Detections {
        header: header(seq),
        grasps: (0..3)
            .map(|k| Grasp {
                x: 10.0 + seq as f32 + k as f32 * 0.1,
                y: 20.0,
                w: 30.0,
                h: 20.0,
                theta_deg: 10.0 * k as f32,
                score: 0.9 / (1.0 + k as f32),
            })
            .collect(),
    }
}

/// Writes `n` frames (with a query first, and detections after each frame) at a fixed clock.
pub fn write_run(path: &Path, n: u64, options: WriterOptions) -> Vec<std::path::PathBuf> {
    let mut w = McapWriter::create(path, options).unwrap();
    w.write(&encode_query(&query()), T0, T0).unwrap();
    for seq in 0..n {
        let t = T0 + seq * FRAME_NS;
        for part in encode_frame(&frame(seq)) {
            w.write(&part, t + 1_000, t).unwrap();
        }
        for part in encode_detections(&detections(seq)) {
            w.write(&part, t + 2_000, t).unwrap();
        }
    }
    w.write(
        &encode_log(&LogLine {
            time_ns: T0 + n * FRAME_NS,
            level: LogLevel::Info,
            name: "camera".into(),
            message: "done".into(),
            file: "camera.rs".into(),
            line: 1,
        }),
        T0 + n * FRAME_NS,
        T0 + n * FRAME_NS,
    )
    .unwrap();
    w.finish().unwrap()
}

/// What a killed recorder leaves: `n` frames written and flushed, the file abandoned without its
/// summary. Returns the active file's path.
pub fn write_killed(path: &Path, n: u64) -> std::path::PathBuf {
    let mut w = McapWriter::create(path, WriterOptions::default()).unwrap();
    for seq in 0..n {
        for part in encode_frame(&frame(seq)) {
            w.write(&part, T0 + seq, T0 + seq).unwrap();
        }
    }
    w.flush().unwrap();
    w.abandon().unwrap()
}
