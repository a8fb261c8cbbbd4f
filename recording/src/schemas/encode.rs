//! Encoders: model values to the messages of their topics.

use foxglove::messages as fg;
use foxglove::Encode;
use serde::Serialize;

use super::*;
use crate::base64;
use crate::model::{
    CameraFrame, Detections, GraspCommand, GraspOutcome, Intrinsics, LogLevel, LogLine,
    SketchQuery, Tensor,
};

fn encode_protobuf<T: Encode>(msg: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(64));
    // A Vec grows as needed, so prost's only failure (insufficient capacity) cannot happen.
    let _ = msg.encode(&mut buf);
    buf
}

fn encode_json<T: Serialize>(msg: &T) -> Vec<u8> {
    // Our types are plain data (no maps with non-string keys), which serde_json always serialises.
    serde_json::to_vec(msg).unwrap_or_default()
}

/// The four messages of one camera frame: colour, depth, calibration, header (in that order; the
/// header comes last so a reader knows the frame is complete).
pub fn encode_frame(frame: &CameraFrame) -> [Encoded; 4] {
    let meta = frame.header.frame;
    let ts = Some(timestamp(frame.header.capture_time_unix_ns));
    let color = fg::RawImage {
        timestamp: ts,
        frame_id: CAMERA_FRAME_ID.to_string(),
        width: meta.width,
        height: meta.height,
        encoding: "rgb8".to_string(),
        step: meta.width * 3,
        data: foxglove::bytes::Bytes::copy_from_slice(&frame.rgb),
    };
    let mut depth_bytes = Vec::with_capacity(frame.depth_mm.len() * 2);
    for d in &frame.depth_mm {
        depth_bytes.extend_from_slice(&d.to_le_bytes());
    }
    let depth = fg::RawImage {
        timestamp: ts,
        frame_id: CAMERA_FRAME_ID.to_string(),
        width: meta.width,
        height: meta.height,
        encoding: "16UC1".to_string(),
        step: meta.width * 2,
        data: depth_bytes.into(),
    };
    let Intrinsics { fx, fy, cx, cy } = meta.intrinsics;
    let (fx, fy, cx, cy) = (f64::from(fx), f64::from(fy), f64::from(cx), f64::from(cy));
    let calibration = fg::CameraCalibration {
        timestamp: ts,
        frame_id: CAMERA_FRAME_ID.to_string(),
        width: meta.width,
        height: meta.height,
        distortion_model: "plumb_bob".to_string(),
        d: vec![0.0; 5],
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    };
    let part = |topic, part, schema, data| Encoded {
        topic,
        service: SERVICE_CAMERA_FRAME,
        part,
        schema,
        data,
    };
    [
        part(
            TOPIC_COLOR,
            "color",
            SchemaKind::RawImage,
            encode_protobuf(&color),
        ),
        part(
            TOPIC_DEPTH,
            "depth",
            SchemaKind::RawImage,
            encode_protobuf(&depth),
        ),
        part(
            TOPIC_CALIBRATION,
            "calibration",
            SchemaKind::CameraCalibration,
            encode_protobuf(&calibration),
        ),
        part(
            TOPIC_FRAME_HEADER,
            "header",
            SchemaKind::Header,
            encode_json(&frame.header),
        ),
    ]
}

pub fn encode_query(query: &SketchQuery) -> Encoded {
    Encoded {
        topic: TOPIC_SKETCH_QUERY,
        service: SERVICE_SKETCH_QUERY,
        part: "query",
        schema: SchemaKind::SketchQuery,
        data: encode_json(query),
    }
}

/// Outline colours by rank: the best grasp green, the rest fading from yellow.
fn rank_color(rank: usize) -> fg::Color {
    if rank == 0 {
        fg::Color {
            r: 0.1,
            g: 0.9,
            b: 0.2,
            a: 1.0,
        }
    } else {
        fg::Color {
            r: 1.0,
            g: 0.8,
            b: 0.1,
            a: (1.0 - 0.08 * rank as f64).max(0.3),
        }
    }
}

/// The detections twice: as a Foxglove overlay (one LINE_LOOP rectangle and one score label per
/// grasp, all stamped with the image's capture time) and as exact values for replay checks.
pub fn encode_detections(det: &Detections) -> [Encoded; 2] {
    let ts = Some(timestamp(det.header.capture_time_unix_ns));
    let mut points = Vec::with_capacity(det.grasps.len());
    let mut texts = Vec::with_capacity(det.grasps.len());
    for (rank, g) in det.grasps.iter().enumerate() {
        let corners = g.corners();
        points.push(fg::PointsAnnotation {
            timestamp: ts,
            r#type: fg::points_annotation::Type::LineLoop as i32,
            points: corners
                .iter()
                .map(|c| fg::Point2 {
                    x: f64::from(c[0]),
                    y: f64::from(c[1]),
                })
                .collect(),
            outline_color: Some(rank_color(rank)),
            outline_colors: Vec::new(),
            fill_color: None,
            thickness: if rank == 0 { 3.0 } else { 1.5 },
            metadata: Vec::new(),
        });
        texts.push(fg::TextAnnotation {
            timestamp: ts,
            position: Some(fg::Point2 {
                x: f64::from(corners[0][0]),
                y: f64::from(corners[0][1]),
            }),
            text: format!("#{} {:.2}", rank + 1, g.score),
            font_size: 12.0,
            text_color: Some(rank_color(rank)),
            background_color: Some(fg::Color {
                r: 0.0,
                g: 0.0,
                b: 0.0,
                a: 0.6,
            }),
            metadata: Vec::new(),
        });
    }
    let annotations = fg::ImageAnnotations {
        timestamp: ts,
        circles: Vec::new(),
        points,
        texts,
        metadata: Vec::new(),
    };
    [
        Encoded {
            topic: TOPIC_ANNOTATIONS,
            service: SERVICE_DETECTIONS,
            part: "annotations",
            schema: SchemaKind::ImageAnnotations,
            data: encode_protobuf(&annotations),
        },
        Encoded {
            topic: TOPIC_DETECTIONS,
            service: SERVICE_DETECTIONS,
            part: "grasps",
            schema: SchemaKind::Detections,
            data: encode_json(det),
        },
    ]
}

pub fn encode_command(cmd: &GraspCommand) -> Encoded {
    Encoded {
        topic: TOPIC_COMMAND,
        service: SERVICE_COMMAND,
        part: "command",
        schema: SchemaKind::GraspCommand,
        data: encode_json(cmd),
    }
}

pub fn encode_outcome(outcome: &GraspOutcome) -> Encoded {
    Encoded {
        topic: TOPIC_OUTCOME,
        service: SERVICE_OUTCOME,
        part: "outcome",
        schema: SchemaKind::GraspOutcome,
        data: encode_json(outcome),
    }
}

/// A tensor on the topic of the service that produced it (`sketch/features`, `image/features`).
pub fn encode_tensor(topic: &'static str, service: &'static str, tensor: &Tensor) -> Encoded {
    let json = TensorJson {
        header: tensor.header.clone(),
        dtype: tensor.dtype,
        shape: tensor.shape.clone(),
        layout: tensor.layout.clone(),
        data: base64::encode(&tensor.data),
    };
    Encoded {
        topic,
        service,
        part: "tensor",
        schema: SchemaKind::Tensor,
        data: encode_json(&json),
    }
}

pub fn encode_log(line: &LogLine) -> Encoded {
    let level = match line.level {
        LogLevel::Debug => fg::log::Level::Debug,
        LogLevel::Info => fg::log::Level::Info,
        LogLevel::Warning => fg::log::Level::Warning,
        LogLevel::Error => fg::log::Level::Error,
        LogLevel::Fatal => fg::log::Level::Fatal,
    };
    let log = fg::Log {
        timestamp: Some(timestamp(line.time_ns)),
        level: level as i32,
        message: line.message.clone(),
        name: line.name.clone(),
        file: line.file.clone(),
        line: line.line,
    };
    Encoded {
        topic: TOPIC_LOG,
        service: SERVICE_LOG,
        part: "log",
        schema: SchemaKind::Log,
        data: encode_protobuf(&log),
    }
}
