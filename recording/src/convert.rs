//! Between the shared-memory payloads of `ipc-types` and the recorded values of [`crate::model`].
//!
//! Both directions are exact: a header, frame or query converted to the model and back is the same
//! bytes, which is what lets replay stand in for the camera and sketch source unnoticed.

use sketchgrasp_ipc_types as ipc;

use crate::model::{
    CameraFrame, Detections, Grasp, GraspCommand, GraspOutcome, Header, SketchQuery, StageStamp,
};

/// A recorded value that does not fit the shared-memory contract.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvertError {
    #[error("message {seq}: unknown pipeline stage {stage:?} in the header stamps")]
    UnknownStage { seq: u64, stage: String },
    #[error(
        "message {seq}: category {category:?} does not fit {} bytes",
        ipc::CATEGORY_CAPACITY
    )]
    Category { seq: u64, category: String },
    #[error("message {seq}: {source}")]
    Query { seq: u64, source: ipc::QueryError },
    #[error("frame {seq}: {what}")]
    Frame { seq: u64, what: String },
}

pub fn header_from_ipc(h: &ipc::Header) -> Header {
    Header {
        seq: h.seq,
        query_id: h.query_id,
        capture_time_unix_ns: h.capture_time_unix_ns,
        stamps: ipc::Stage::ALL
            .iter()
            .map(|&s| {
                let st = h.stamp(s);
                StageStamp {
                    stage: s.name().to_string(),
                    received_ns: st.received_ns,
                    computed_ns: st.computed_ns,
                    published_ns: st.published_ns,
                }
            })
            .collect(),
        frame: h.frame,
        tensor: h.tensor,
        category: h.category.as_str().to_string(),
    }
}

pub fn header_to_ipc(h: &Header) -> Result<ipc::Header, ConvertError> {
    let mut out = ipc::Header {
        seq: h.seq,
        query_id: h.query_id,
        capture_time_unix_ns: h.capture_time_unix_ns,
        ..Default::default()
    };
    for st in &h.stamps {
        let stage = ipc::Stage::ALL
            .into_iter()
            .find(|s| s.name() == st.stage)
            .ok_or_else(|| ConvertError::UnknownStage {
                seq: h.seq,
                stage: st.stage.clone(),
            })?;
        *out.stamp_mut(stage) = ipc::StageStamp {
            received_ns: st.received_ns,
            computed_ns: st.computed_ns,
            published_ns: st.published_ns,
        };
    }
    out.frame = h.frame;
    out.tensor = h.tensor;
    out.category = ipc::Category::new(&h.category).ok_or_else(|| ConvertError::Category {
        seq: h.seq,
        category: h.category.clone(),
    })?;
    Ok(out)
}

/// A `camera/frame` sample: RGB8 rows then native-endian u16 depth, sized by `header.frame`.
pub fn frame_from_ipc(h: &ipc::Header, payload: &[u8]) -> Result<CameraFrame, ConvertError> {
    let (w, ht) = (h.frame.width as usize, h.frame.height as usize);
    if payload.len() != ipc::frame_len(w, ht) {
        return Err(ConvertError::Frame {
            seq: h.seq,
            what: format!(
                "payload has {} bytes, a {w}×{ht} frame needs {}",
                payload.len(),
                ipc::frame_len(w, ht)
            ),
        });
    }
    let (rgb, depth) = payload.split_at(ipc::frame_depth_offset(w, ht));
    Ok(CameraFrame {
        header: header_from_ipc(h),
        rgb: rgb.to_vec(),
        depth_mm: depth
            .chunks_exact(2)
            .map(|b| u16::from_ne_bytes([b[0], b[1]]))
            .collect(),
    })
}

/// Byte length of the `camera/frame` payload for this frame.
pub fn frame_payload_len(frame: &CameraFrame) -> usize {
    ipc::frame_len(
        frame.header.frame.width as usize,
        frame.header.frame.height as usize,
    )
}

/// Writes a frame into a `camera/frame` payload of [`frame_payload_len`] bytes.
pub fn frame_to_ipc(frame: &CameraFrame, out: &mut [u8]) -> Result<ipc::Header, ConvertError> {
    let (w, h) = (
        frame.header.frame.width as usize,
        frame.header.frame.height as usize,
    );
    let seq = frame.header.seq;
    if frame.rgb.len() != w * h * 3 || frame.depth_mm.len() != w * h {
        return Err(ConvertError::Frame {
            seq,
            what: format!(
                "{} colour bytes and {} depth values do not make a {w}×{h} frame",
                frame.rgb.len(),
                frame.depth_mm.len()
            ),
        });
    }
    if out.len() != ipc::frame_len(w, h) {
        return Err(ConvertError::Frame {
            seq,
            what: format!(
                "the payload buffer has {} bytes, the frame needs {}",
                out.len(),
                ipc::frame_len(w, h)
            ),
        });
    }
    let (rgb, depth) = out.split_at_mut(ipc::frame_depth_offset(w, h));
    rgb.copy_from_slice(&frame.rgb);
    for (o, d) in depth.chunks_exact_mut(2).zip(&frame.depth_mm) {
        o.copy_from_slice(&d.to_ne_bytes());
    }
    header_to_ipc(&frame.header)
}

pub fn query_from_ipc(h: &ipc::Header, q: &ipc::SketchQuery) -> Result<SketchQuery, ConvertError> {
    let strokes = q
        .strokes()
        .map_err(|source| ConvertError::Query { seq: h.seq, source })?;
    let mut header = header_from_ipc(h);
    // The payload's id and category are the query's own; keep them even if the header lags.
    header.query_id = q.query_id;
    let word = (!q.category.is_empty()).then(|| q.category.as_str().to_string());
    Ok(SketchQuery {
        header,
        strokes: strokes.iter().map(|s| s.to_vec()).collect(),
        word,
    })
}

/// The recorded query as a header and payload. The header's query id wins (it is the one the
/// query was sent with).
pub fn query_to_ipc(q: &SketchQuery) -> Result<(ipc::Header, ipc::SketchQuery), ConvertError> {
    let header = header_to_ipc(&q.header)?;
    let word = q.word.as_deref().unwrap_or("");
    let category = ipc::Category::new(word).ok_or_else(|| ConvertError::Category {
        seq: q.header.seq,
        category: word.to_string(),
    })?;
    let payload = ipc::SketchQuery::from_strokes(
        q.header.query_id,
        category,
        q.strokes.iter().map(|s| &s[..]),
    )
    .map_err(|source| ConvertError::Query {
        seq: q.header.seq,
        source,
    })?;
    Ok((header, payload))
}

pub fn detections_from_ipc(h: &ipc::Header, d: &ipc::GraspDetections) -> Detections {
    Detections {
        header: header_from_ipc(h),
        grasps: d.as_slice().iter().map(|&g| Grasp::from(g)).collect(),
    }
}

pub fn detections_to_ipc(
    d: &Detections,
) -> Result<(ipc::Header, ipc::GraspDetections), ConvertError> {
    let mut out = ipc::GraspDetections::default();
    let n = d.grasps.len().min(ipc::MAX_DETECTIONS);
    for (o, g) in out.grasps.iter_mut().zip(&d.grasps) {
        *o = (*g).into();
    }
    out.count = n as u32;
    Ok((header_to_ipc(&d.header)?, out))
}

pub fn command_from_ipc(h: &ipc::Header, c: &ipc::GraspCommand) -> GraspCommand {
    GraspCommand {
        header: header_from_ipc(h),
        valid: c.valid != 0,
        position_base_m: c.position_base_m,
        orientation_base_xyzw: c.orientation_base_xyzw,
        pre_grasp_base_m: c.pre_grasp_base_m,
        approach_base: c.approach_base,
        width_m: c.width_m,
        grasp: c.grasp.into(),
    }
}

pub fn outcome_from_ipc(h: &ipc::Header, o: &ipc::GraspOutcome) -> GraspOutcome {
    GraspOutcome {
        header: header_from_ipc(h),
        status: o.status,
        grasp: (o.has_grasp != 0).then(|| o.grasp.into()),
        width_m: o.width_m,
        grasped_category: o.grasped_category.as_str().to_string(),
        depth_source: o.depth_source,
    }
}

/// An `[f32]` feature payload as a tensor: `sketch/features` is a `C` vector, `image/features`
/// `1 × H × W × C` NHWC (shape from the header's tensor meta).
pub fn features_from_ipc(h: &ipc::Header, values: &[f32], image: bool) -> crate::model::Tensor {
    let t = &h.tensor;
    let (shape, layout) = if image {
        // Fc may hold several views of the frame back to back (ipc-types: IMAGE_FEATURES).
        let views = if t.is_empty() {
            1
        } else {
            (values.len() / t.len()).max(1) as u32
        };
        (vec![views, t.height, t.width, t.channels], "NHWC")
    } else {
        (vec![values.len() as u32], "C")
    };
    let mut data = Vec::with_capacity(values.len() * 4);
    for v in values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    crate::model::Tensor {
        header: header_from_ipc(h),
        dtype: crate::model::DType::F32,
        shape,
        layout: layout.to_string(),
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_features_record_their_views_in_the_shape() {
        let h = ipc::Header {
            tensor: ipc::TensorMeta {
                height: 3,
                width: 4,
                channels: 2,
                stride: 8,
            },
            ..Default::default()
        };
        let one = features_from_ipc(&h, &[0.5; 24], true);
        assert_eq!(one.shape, vec![1, 3, 4, 2]);
        assert_eq!(one.data.len(), 24 * 4);
        let two = features_from_ipc(&h, &[0.5; 48], true);
        assert_eq!(two.shape, vec![2, 3, 4, 2]);
        assert_eq!(features_from_ipc(&h, &[0.5; 5], false).shape, vec![5]);
    }

    fn ipc_header() -> ipc::Header {
        let mut h = ipc::Header {
            seq: 12,
            query_id: 3,
            capture_time_unix_ns: 1_760_000_000_000_000_123,
            ..Default::default()
        };
        h.stamp_mut(ipc::Stage::Camera).computed_ns = 77;
        h.stamp_mut(ipc::Stage::GraspDetector).published_ns = 99;
        h.frame = ipc::FrameMeta {
            width: 4,
            height: 2,
            intrinsics: ipc::Intrinsics {
                fx: 615.1,
                fy: 614.9,
                cx: 1.5,
                cy: 0.5,
            },
            source: ipc::frame_source::SYNTHETIC,
            has_depth: 1,
            scene_seed: 42,
            scene_width: 4,
            scene_height: 2,
        };
        h.category = ipc::Category::new("cup").unwrap();
        h
    }

    #[test]
    fn header_and_frame_round_trip_exactly() {
        let h = ipc_header();
        assert_eq!(header_to_ipc(&header_from_ipc(&h)).unwrap(), h);
        let payload: Vec<u8> = (0..ipc::frame_len(4, 2)).map(|i| (i * 31) as u8).collect();
        let frame = frame_from_ipc(&h, &payload).unwrap();
        let mut out = vec![0u8; frame_payload_len(&frame)];
        let back = frame_to_ipc(&frame, &mut out).unwrap();
        assert_eq!((back, out), (h, payload));
        let err = frame_from_ipc(&h, &[0u8; 7]).unwrap_err();
        assert!(err.to_string().contains("frame 12"), "{err}");
    }

    #[test]
    fn query_round_trips_and_bad_input_is_named() {
        let h = ipc_header();
        let strokes: [&[[f32; 2]]; 2] = [&[[0.0, 1.0], [2.5, 3.0]], &[[9.0, 9.5]]];
        let q =
            ipc::SketchQuery::from_strokes(3, ipc::Category::new("cup").unwrap(), strokes).unwrap();
        let model = query_from_ipc(&h, &q).unwrap();
        assert_eq!(model.word.as_deref(), Some("cup"));
        let (h2, q2) = query_to_ipc(&model).unwrap();
        assert_eq!((h2, q2), (h, q));

        let mut bad = model.clone();
        bad.header.stamps[0].stage = "teleporter".into();
        let err = query_to_ipc(&bad).unwrap_err();
        assert!(err.to_string().contains("teleporter"), "{err}");
        let mut bad = model;
        bad.word = Some("x".repeat(40));
        assert!(matches!(
            query_to_ipc(&bad),
            Err(ConvertError::Category { .. })
        ));
    }

    #[test]
    fn outcomes_carry_the_depth_source_and_old_ones_read_as_frame() {
        let h = ipc_header();
        let o = ipc::GraspOutcome {
            status: ipc::outcome_status::UNJUDGED,
            has_grasp: 1,
            width_m: 0.05,
            depth_source: ipc::depth_source::PLANE,
            ..Default::default()
        };
        let m = outcome_from_ipc(&h, &o);
        assert_eq!(m.depth_source, ipc::depth_source::PLANE);
        let e = crate::schemas::encode_outcome(&m);
        assert_eq!(crate::schemas::decode_outcome(&e.data).unwrap(), m);
        // A recording from before the field: no `depth_source` in its JSON.
        let mut v: serde_json::Value = serde_json::from_slice(&e.data).unwrap();
        assert_eq!(v["depth_source"], 1);
        v.as_object_mut().unwrap().remove("depth_source");
        let old = crate::schemas::decode_outcome(&serde_json::to_vec(&v).unwrap()).unwrap();
        assert_eq!(old.depth_source, ipc::depth_source::FRAME);
        assert_eq!(old.status, m.status);
    }

    #[test]
    fn detections_round_trip() {
        let h = ipc_header();
        let mut d = ipc::GraspDetections {
            count: 2,
            ..Default::default()
        };
        d.grasps[0].score = 0.75;
        d.grasps[1].theta_deg = 170.0;
        let m = detections_from_ipc(&h, &d);
        assert_eq!(m.grasps.len(), 2);
        assert_eq!(detections_to_ipc(&m).unwrap(), (h, d));
    }
}
