//! Decoders: recorded bytes back to model values, each error naming its topic.

use foxglove::messages as fg;
use foxglove::Decode;
use serde::Deserialize;

use super::*;
use crate::base64;
use crate::model::{CameraFrame, Detections, GraspCommand, GraspOutcome, SketchQuery, Tensor};

fn protobuf<T: Decode<Error = prost_decode::DecodeError>>(
    topic: &str,
    schema: &'static str,
    data: &[u8],
) -> Result<T, DecodeError> {
    T::decode(data).map_err(|source| DecodeError::Protobuf {
        topic: topic.to_string(),
        schema,
        source,
    })
}

fn json<'a, T: Deserialize<'a>>(
    topic: &str,
    schema: &'static str,
    data: &'a [u8],
) -> Result<T, DecodeError> {
    serde_json::from_slice(data).map_err(|source| DecodeError::Json {
        topic: topic.to_string(),
        schema,
        source,
    })
}

fn invalid(topic: &str, what: String) -> DecodeError {
    DecodeError::Invalid {
        topic: topic.to_string(),
        what,
    }
}

/// The parts of a camera frame as recorded, in any order; [`decode_frame`] checks they agree.
pub struct FrameParts<'a> {
    pub color: &'a [u8],
    pub depth: &'a [u8],
    pub calibration: &'a [u8],
    pub header: &'a [u8],
}

/// Puts a camera frame back together from its four topics.
pub fn decode_frame(parts: &FrameParts<'_>) -> Result<CameraFrame, DecodeError> {
    let color: fg::RawImage = protobuf(TOPIC_COLOR, "foxglove.RawImage", parts.color)?;
    let depth: fg::RawImage = protobuf(TOPIC_DEPTH, "foxglove.RawImage", parts.depth)?;
    let calib: fg::CameraCalibration = protobuf(
        TOPIC_CALIBRATION,
        "foxglove.CameraCalibration",
        parts.calibration,
    )?;
    let header: Header = json(TOPIC_FRAME_HEADER, "sketchgrasp.Header", parts.header)?;
    let (w, h) = (header.frame.width, header.frame.height);
    if color.encoding != "rgb8" || color.step != w * 3 || color.data.len() != (w * h * 3) as usize {
        return Err(invalid(
            TOPIC_COLOR,
            format!(
                "expected a packed rgb8 image of {w}×{h} (the header's frame size, {} bytes), got encoding {:?}, {}×{}, step {}, {} bytes",
                w * h * 3,
                color.encoding,
                color.width,
                color.height,
                color.step,
                color.data.len()
            ),
        ));
    }
    if depth.encoding != "16UC1"
        || (depth.width, depth.height) != (w, h)
        || depth.step != w * 2
        || depth.data.len() != (w * h * 2) as usize
    {
        return Err(invalid(
            TOPIC_DEPTH,
            format!(
                "expected a packed 16UC1 image of {w}×{h} like the colour image, got encoding {:?}, {}×{}, step {}, {} bytes",
                depth.encoding,
                depth.width,
                depth.height,
                depth.step,
                depth.data.len()
            ),
        ));
    }
    if calib.k.len() != 9 {
        return Err(invalid(
            TOPIC_CALIBRATION,
            format!("K must have 9 entries, got {}", calib.k.len()),
        ));
    }
    let stamp = timestamp_ns(color.timestamp);
    if stamp != timestamp(header.capture_time_unix_ns).total_nanos() {
        return Err(invalid(
            TOPIC_FRAME_HEADER,
            format!(
                "frame {} header capture time {} ns does not match its image timestamp {} ns",
                header.seq, header.capture_time_unix_ns, stamp
            ),
        ));
    }
    Ok(CameraFrame {
        header,
        rgb: color.data.to_vec(),
        depth_mm: depth
            .data
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect(),
    })
}

pub fn decode_query(data: &[u8]) -> Result<SketchQuery, DecodeError> {
    json(TOPIC_SKETCH_QUERY, "sketchgrasp.SketchQuery", data)
}

pub fn decode_detections(data: &[u8]) -> Result<Detections, DecodeError> {
    json(TOPIC_DETECTIONS, "sketchgrasp.Detections", data)
}

pub fn decode_command(data: &[u8]) -> Result<GraspCommand, DecodeError> {
    json(TOPIC_COMMAND, "sketchgrasp.GraspCommand", data)
}

pub fn decode_outcome(data: &[u8]) -> Result<GraspOutcome, DecodeError> {
    json(TOPIC_OUTCOME, "sketchgrasp.GraspOutcome", data)
}

pub fn decode_annotations(data: &[u8]) -> Result<fg::ImageAnnotations, DecodeError> {
    protobuf(TOPIC_ANNOTATIONS, "foxglove.ImageAnnotations", data)
}

pub fn decode_log(data: &[u8]) -> Result<fg::Log, DecodeError> {
    protobuf(TOPIC_LOG, "foxglove.Log", data)
}

pub fn decode_tensor(topic: &str, data: &[u8]) -> Result<Tensor, DecodeError> {
    let t: TensorJson = json(topic, "sketchgrasp.Tensor", data)?;
    let bytes = base64::decode(&t.data)
        .ok_or_else(|| invalid(topic, "tensor data is not valid base64".to_string()))?;
    let elems: u64 = t.shape.iter().map(|&d| u64::from(d)).product();
    if elems * t.dtype.size() as u64 != bytes.len() as u64 {
        return Err(invalid(
            topic,
            format!(
                "tensor of shape {:?} {:?} needs {} bytes, data has {}",
                t.shape,
                t.dtype,
                elems * t.dtype.size() as u64,
                bytes.len()
            ),
        ));
    }
    if t.layout.chars().count() != t.shape.len() {
        return Err(invalid(
            topic,
            format!(
                "layout {:?} names {} axes but the shape has {}",
                t.layout,
                t.layout.chars().count(),
                t.shape.len()
            ),
        ));
    }
    Ok(Tensor {
        header: t.header,
        dtype: t.dtype,
        shape: t.shape,
        layout: t.layout,
        data: bytes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Intrinsics;
    use crate::model::{FrameMeta, Grasp, StageStamp};
    use crate::schemas::{encode_detections, encode_frame, encode_tensor};

    fn header() -> Header {
        Header {
            seq: 7,
            query_id: 3,
            capture_time_unix_ns: 1_700_000_000_123_456_789,
            stamps: vec![StageStamp {
                stage: "camera".into(),
                received_ns: 10,
                computed_ns: 20,
                published_ns: 30,
            }],
            frame: FrameMeta {
                width: 5,
                height: 3,
                intrinsics: Intrinsics {
                    fx: 615.0,
                    fy: 615.5,
                    cx: 320.25,
                    cy: 240.0,
                },
                source: 1,
                has_depth: 1,
                scene_seed: 99,
                scene_width: 5,
                scene_height: 3,
            },
            tensor: Default::default(),
            category: "banana".into(),
        }
    }

    #[test]
    fn frame_round_trips_through_its_four_topics() {
        let (w, h) = (5u32, 3u32);
        let frame = CameraFrame {
            header: header(),
            rgb: (0..w * h * 3).map(|i| (i * 7) as u8).collect(),
            depth_mm: (0..w * h).map(|i| (i * 997) as u16).collect(),
        };
        let [c, d, k, hd] = encode_frame(&frame);
        assert_eq!(hd.part, "header");
        let back = decode_frame(&FrameParts {
            color: &c.data,
            depth: &d.data,
            calibration: &k.data,
            header: &hd.data,
        })
        .unwrap();
        assert_eq!(back, frame);
        // Depth mixed up with colour is caught, naming the topic.
        let err = decode_frame(&FrameParts {
            color: &d.data,
            depth: &d.data,
            calibration: &k.data,
            header: &hd.data,
        })
        .unwrap_err();
        assert!(err.to_string().contains(TOPIC_COLOR), "{err}");
    }

    #[test]
    fn annotations_are_stamped_like_their_image_and_exact_values_survive() {
        let det = Detections {
            header: header(),
            grasps: vec![
                Grasp {
                    x: 100.1,
                    y: 50.7,
                    w: 40.0,
                    h: 20.0,
                    theta_deg: 30.0,
                    score: 0.912_345_7,
                },
                Grasp {
                    x: 1.0e-7,
                    y: f32::MAX,
                    w: 0.1,
                    h: 3.0,
                    theta_deg: 179.9,
                    score: 0.1,
                },
            ],
        };
        let [ann, exact] = encode_detections(&det);
        let a = decode_annotations(&ann.data).unwrap();
        let image_ts = timestamp(det.header.capture_time_unix_ns);
        assert_eq!(a.timestamp, Some(image_ts));
        assert_eq!(a.points.len(), 2);
        assert_eq!(a.texts.len(), 2);
        for p in &a.points {
            assert_eq!(p.timestamp, Some(image_ts));
            assert_eq!(p.r#type, fg::points_annotation::Type::LineLoop as i32);
            assert_eq!(p.points.len(), 4);
        }
        assert!(a.texts[0].text.contains("0.91"), "{}", a.texts[0].text);
        let back = decode_detections(&exact.data).unwrap();
        for (g, b) in det.grasps.iter().zip(&back.grasps) {
            assert_eq!(g.score.to_bits(), b.score.to_bits());
            assert_eq!(g.y.to_bits(), b.y.to_bits());
            assert_eq!(g.x.to_bits(), b.x.to_bits());
        }
        assert_eq!(back, det);
    }

    #[test]
    fn tensor_round_trips_and_rejects_inconsistent_shape() {
        let data: Vec<u8> = (0..24)
            .flat_map(|i: u32| (i as f32).to_le_bytes())
            .collect();
        let t = Tensor {
            header: header(),
            dtype: DType::F32,
            shape: vec![1, 2, 3, 4],
            layout: "NHWC".into(),
            data,
        };
        let e = encode_tensor(TOPIC_IMAGE_FEATURES, SERVICE_IMAGE_FEATURES, &t);
        assert_eq!(decode_tensor(e.topic, &e.data).unwrap(), t);
        let mut bad = t.clone();
        bad.shape = vec![1, 2, 3, 5];
        let e = encode_tensor(TOPIC_IMAGE_FEATURES, SERVICE_IMAGE_FEATURES, &bad);
        let err = decode_tensor(e.topic, &e.data).unwrap_err();
        assert!(err.to_string().contains("needs 120 bytes"), "{err}");
    }

    #[test]
    fn bad_bytes_name_the_topic() {
        let err = decode_query(b"{\"strokes\": 3}").unwrap_err();
        assert!(err.to_string().contains(TOPIC_SKETCH_QUERY), "{err}");
        let err = decode_annotations(&[0xff, 0xff, 0xff]).unwrap_err();
        assert!(
            err.to_string().contains("foxglove.ImageAnnotations"),
            "{err}"
        );
    }
}
