//! Inference with the candle network, the same decoding the runtime does: top-`pre_nms_top_n`
//! anchors → decode, clip, drop small, NMS → `post_nms_top_n` proposals → ROI head → softmax →
//! per orientation class: decode its deltas, clip, score threshold, NMS → rank by score → top
//! `detections_per_image` grasps, each rotated by its bin centre. Used for evaluation during
//! training and by the parity test.

use crate::boxes::{self, BoxF};
use crate::error::Result;
use crate::graph::SketchGraph;
use crate::net::{softmax_last, Network};
use crate::trainer::proposals;
use candle_core::Tensor;
use sketchgrasp_model::config::RoiDecode;
use sketchgrasp_model::grasp::{class_to_angle, Grasp};

/// Every intermediate of one forward pass, for parity checks.
pub struct Detection {
    /// Fc `[C, h, w]` flattened.
    pub fc: Vec<f32>,
    pub fs: Vec<f32>,
    pub rpn_logits: Vec<f32>,
    pub rpn_deltas: Vec<f32>,
    pub proposals: Vec<BoxF>,
    pub grasps: Vec<Grasp>,
    pub feature_size: (usize, usize),
}

/// Run the eval-mode network on an RGB `[0,1]` HWC image and one sketch graph.
pub fn detect(
    net: &Network,
    rgb: &[f32],
    width: usize,
    height: usize,
    graph: &SketchGraph,
) -> Result<Detection> {
    let img = net.image_tensor(rgb, height, width)?;
    let fc = net.trunk(&img, false)?;
    let fs = net.sketch(&[graph], false)?.get(0)?;
    detect_with_features(net, &fc, &fs, width, height)
}

/// The detector stages on precomputed Fc `[1, C, h, w]` and Fs `[C]` (a scene is encoded once
/// for all its queries).
pub fn detect_with_features(
    net: &Network,
    fc: &Tensor,
    fs: &Tensor,
    width: usize,
    height: usize,
) -> Result<Detection> {
    let (_, _, fh, fw) = fc.dims4()?;
    let f = net.fuse(fc, fs)?;
    let rpn = net.rpn(&f)?;
    let logits: Vec<f32> = rpn.logits.to_vec1()?;
    let deltas: Vec<f32> = rpn.deltas.flatten_all()?.to_vec1()?;
    let anchors = boxes::anchors(&net.config.rpn, net.config.trunk.stride(), fh, fw);
    let rc = &net.config.rpn;
    let (props, _) = proposals(
        net,
        &logits,
        &deltas,
        &anchors,
        width,
        height,
        rc.pre_nms_top_n,
        rc.post_nms_top_n,
    );
    let mut grasps = Vec::new();
    if !props.is_empty() {
        let feats = net.roi_features(&f)?;
        let (cls, bbox) = net.roi_head(&feats, fh, fw, &props)?;
        let mut probs: Vec<Vec<f32>> = softmax_last(&cls)?.to_vec2()?;
        let bbox: Vec<Vec<f32>> = bbox.to_vec2()?;
        let h = &net.config.roi_head;
        let best_class = h.decode == RoiDecode::BestClass;
        if best_class {
            // The runtime's best-class decode: one candidate per ROI at its best orientation,
            // scored 1 − p(background).
            for row in &mut probs {
                let best = (1..row.len()).fold(1, |b, c| if row[c] > row[b] { c } else { b });
                let fg = 1.0 - row[0];
                row.iter_mut().skip(1).for_each(|p| *p = 0.0);
                row[best] = fg;
            }
        }
        let mut candidates: Vec<(BoxF, f32, usize)> = Vec::new();
        for c in 1..h.num_classes {
            let mut cand = Vec::new();
            let mut scores = Vec::new();
            for (i, p) in props.iter().enumerate() {
                let s = probs[i][c];
                if s <= h.score_threshold {
                    continue;
                }
                let b = boxes::decode(p, &bbox[i][4 * c..4 * c + 4], &h.box_weights);
                let b = boxes::clip(&b, width as f32, height as f32);
                if b[2] - b[0] > 0.0 && b[3] - b[1] > 0.0 {
                    cand.push(b);
                    scores.push(s);
                }
            }
            if best_class {
                // NMS across classes below.
                candidates.extend(cand.into_iter().zip(scores).map(|(b, s)| (b, s, c)));
                continue;
            }
            let order = boxes::argsort_desc(&scores);
            for k in boxes::nms(&cand, &order, h.nms_threshold, usize::MAX) {
                grasps.push(grasp_of(&cand[k], scores[k], c));
            }
        }
        if best_class {
            let rects: Vec<BoxF> = candidates.iter().map(|c| c.0).collect();
            let scores: Vec<f32> = candidates.iter().map(|c| c.1).collect();
            let order = boxes::argsort_desc(&scores);
            for k in boxes::nms(&rects, &order, h.nms_threshold, usize::MAX) {
                grasps.push(grasp_of(&rects[k], scores[k], candidates[k].2));
            }
        }
        grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
        grasps.truncate(h.detections_per_image);
    }
    Ok(Detection {
        fc: fc.flatten_all()?.to_vec1()?,
        fs: fs.to_vec1()?,
        rpn_logits: logits,
        rpn_deltas: deltas,
        proposals: props,
        grasps,
        feature_size: (fh, fw),
    })
}

fn grasp_of(b: &BoxF, score: f32, class: usize) -> Grasp {
    Grasp {
        x: 0.5 * (b[0] + b[2]),
        y: 0.5 * (b[1] + b[3]),
        w: b[2] - b[0],
        h: b[3] - b[1],
        theta_deg: class_to_angle(class),
        score,
    }
}
