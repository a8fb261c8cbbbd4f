//! From the ROI head's outputs to ranked grasps: per-class decode, per-class NMS, rank, top-k.
//!
//! For ROI `i` (a proposal box) and orientation class `c ∈ 1..K`: score = softmax(logits_i)[c];
//! kept when `score > score_threshold`. Its de-rotated rectangle is the proposal moved by the class's
//! deltas (channels `4c..4c+4`, `roi_head.box_weights`), clipped to the image; rectangles narrower
//! than [`MIN_BOX_SIZE`] on either side are dropped. NMS runs per class on these axis-aligned
//! rectangles (torchvision's `batched_nms`), the survivors are ranked by score, the best
//! `detections_per_image` kept, then the first `top_k` returned. The grasp is the rectangle's centre
//! and size with `θ = 10°·c mod 180` (the bin centre): `w` is the rectangle's x extent (the opening
//! before rotation), `h` its y extent (the jaw size).

use crate::boxes::{batched_nms, decode, BoxXyxy};
use sketchgrasp_model::config::{RoiDecode, RoiHeadConfig};
use sketchgrasp_model::grasp::{class_to_angle, Grasp};

/// Smallest side a decoded rectangle may have, in pixels (torchvision's `remove_small_boxes(1e-2)`).
pub const MIN_BOX_SIZE: f32 = 1e-2;

/// Softmax of one row, stable against large logits.
pub fn softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let exps: Vec<f32> = logits.iter().map(|&l| (l - max).exp()).collect();
    let sum: f32 = exps.iter().sum();
    exps.iter().map(|e| e / sum).collect()
}

/// One candidate before NMS: which ROI and class it came from, its rectangle and score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    pub roi: usize,
    pub class: usize,
    pub rect: BoxXyxy,
    pub score: f32,
}

impl Candidate {
    pub fn to_grasp(&self) -> Grasp {
        let (x, y) = self.rect.centre();
        Grasp {
            x,
            y,
            w: self.rect.width(),
            h: self.rect.height(),
            theta_deg: class_to_angle(self.class),
            score: self.score,
        }
    }
}

/// Ranked grasps from `n` proposals, their `n × K` class logits and `n × 4K` box deltas, in an
/// image of `width × height` pixels.
pub fn decode_grasps(
    cfg: &RoiHeadConfig,
    proposals: &[BoxXyxy],
    class_logits: &[f32],
    box_deltas: &[f32],
    width: f32,
    height: f32,
    top_k: usize,
) -> Vec<Grasp> {
    let k = cfg.num_classes;
    debug_assert_eq!(class_logits.len(), proposals.len() * k);
    debug_assert_eq!(box_deltas.len(), proposals.len() * 4 * k);
    let mut cands = Vec::new();
    for (i, p) in proposals.iter().enumerate() {
        let mut probs = softmax(&class_logits[i * k..(i + 1) * k]);
        if cfg.decode == RoiDecode::BestClass {
            // One candidate: the best orientation carries the ROI's whole foreground probability.
            let best = (1..k).fold(1, |b, c| if probs[c] > probs[b] { c } else { b });
            let fg = 1.0 - probs[0];
            probs.iter_mut().skip(1).for_each(|p| *p = 0.0);
            probs[best] = fg;
        }
        for (c, &score) in probs.iter().enumerate().skip(1) {
            // NaN scores (broken weights) are dropped too.
            if score.is_nan() || score <= cfg.score_threshold {
                continue;
            }
            let o = (i * k + c) * 4;
            let d = [
                box_deltas[o],
                box_deltas[o + 1],
                box_deltas[o + 2],
                box_deltas[o + 3],
            ];
            let rect = decode(p, d, cfg.box_weights).clip(width, height);
            if !rect.is_finite() || rect.width() < MIN_BOX_SIZE || rect.height() < MIN_BOX_SIZE {
                continue;
            }
            cands.push(Candidate {
                roi: i,
                class: c,
                rect,
                score,
            });
        }
    }
    let rects: Vec<BoxXyxy> = cands.iter().map(|c| c.rect).collect();
    let scores: Vec<f32> = cands.iter().map(|c| c.score).collect();
    let labels: Vec<usize> = match cfg.decode {
        RoiDecode::PerClass => cands.iter().map(|c| c.class).collect(),
        RoiDecode::BestClass => vec![1; cands.len()],
    };
    let keep = batched_nms(&rects, &scores, &labels, cfg.nms_threshold);
    keep.into_iter()
        .take(cfg.detections_per_image.min(top_k))
        .map(|i| cands[i].to_grasp())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::encode;
    use sketchgrasp_model::config::ModelConfig;

    fn planted_logits(k: usize, class: usize, strength: f32) -> Vec<f32> {
        let mut l = vec![0.0; k];
        l[class] = strength;
        l
    }

    #[test]
    fn planted_logits_decode_to_the_expected_rotated_rectangles() {
        let cfg = ModelConfig::paper().roi_head;
        let k = cfg.num_classes;
        let proposals = [
            BoxXyxy::new(100.0, 100.0, 160.0, 140.0),
            BoxXyxy::new(300.0, 200.0, 340.0, 260.0),
            BoxXyxy::new(0.0, 0.0, 50.0, 50.0),
        ];
        // ROI 0 → class 9 (90°), moved to a 40×20 rectangle centred at (120, 110).
        // ROI 1 → class 18 (0°), unchanged box. ROI 2 → background: no grasp.
        let target0 = BoxXyxy::from_centre(120.0, 110.0, 40.0, 20.0);
        let mut logits = Vec::new();
        logits.extend(planted_logits(k, 9, 12.0));
        logits.extend(planted_logits(k, 18, 10.0));
        logits.extend(planted_logits(k, 0, 12.0));
        let mut deltas = vec![0.0; 3 * 4 * k];
        let d0 = encode(&proposals[0], &target0, cfg.box_weights);
        deltas[(9) * 4..(9) * 4 + 4].copy_from_slice(&d0);
        // A decoy delta on another class of ROI 0 must not leak into class 9.
        deltas[(3) * 4] = 5.0;
        let grasps = decode_grasps(&cfg, &proposals, &logits, &deltas, 640.0, 480.0, 10);
        assert_eq!(grasps.len(), 2, "{grasps:?}");
        let g0 = grasps[0];
        assert!(
            (g0.x - 120.0).abs() < 1e-3 && (g0.y - 110.0).abs() < 1e-3,
            "{g0:?}"
        );
        assert!(
            (g0.w - 40.0).abs() < 1e-3 && (g0.h - 20.0).abs() < 1e-3,
            "{g0:?}"
        );
        assert_eq!(g0.theta_deg, 90.0);
        let p0 = softmax(&planted_logits(k, 9, 12.0))[9];
        assert!((g0.score - p0).abs() < 1e-6);
        // θ = 90°: the opening (w = 40) spans the screen's y axis.
        let ys: Vec<f32> = g0.corners().iter().map(|c| c[1]).collect();
        let span = ys.iter().cloned().fold(f32::MIN, f32::max)
            - ys.iter().cloned().fold(f32::MAX, f32::min);
        assert!((span - 40.0).abs() < 1e-3);
        let g1 = grasps[1];
        assert_eq!(
            (g1.x, g1.y, g1.w, g1.h, g1.theta_deg),
            (320.0, 230.0, 40.0, 60.0, 0.0)
        );
        assert!(g1.score < g0.score);
        // top_k truncates the ranking.
        assert_eq!(
            decode_grasps(&cfg, &proposals, &logits, &deltas, 640.0, 480.0, 1),
            vec![g0]
        );
    }

    #[test]
    fn best_class_decode_scores_rois_by_foreground_and_suppresses_across_classes() {
        let mut cfg = ModelConfig::paper().roi_head;
        let k = cfg.num_classes;
        let proposals = [
            BoxXyxy::new(100.0, 100.0, 140.0, 120.0),
            BoxXyxy::new(300.0, 100.0, 340.0, 120.0),
            BoxXyxy::new(301.0, 100.0, 341.0, 120.0),
        ];
        let deltas = vec![0.0; 3 * 4 * k];
        // ROI 0: foreground spread over bins 4, 5, 6 (5 the largest); ROI 1: one bin, half
        // background; ROI 2 overlaps ROI 1 with another best bin and less foreground.
        let mut logits = vec![0.0; 3 * k];
        logits[0] = -10.0;
        logits[4] = 3.0;
        logits[5] = 3.5;
        logits[6] = 3.0;
        logits[k] = 5.0;
        logits[k + 9] = 5.0;
        logits[2 * k] = 6.0;
        logits[2 * k + 3] = 5.0;
        let reference = |row: &[f32]| -> (usize, f32) {
            // Literal: the probabilities, the best foreground bin, 1 − p(background).
            let e: Vec<f64> = row.iter().map(|&l| (l as f64).exp()).collect();
            let z: f64 = e.iter().sum();
            let best = (1..k).max_by(|&a, &b| e[a].total_cmp(&e[b])).unwrap();
            (best, (1.0 - e[0] / z) as f32)
        };
        cfg.decode = RoiDecode::BestClass;
        let g = decode_grasps(&cfg, &proposals, &logits, &deltas, 640.0, 480.0, 10);
        assert_eq!(
            g.len(),
            2,
            "ROI 2 is suppressed by ROI 1 across classes: {g:?}"
        );
        let (c0, s0) = reference(&logits[..k]);
        let (c1, s1) = reference(&logits[k..2 * k]);
        assert_eq!((g[0].x, g[0].theta_deg), (120.0, class_to_angle(c0)));
        assert!((g[0].score - s0).abs() < 1e-5, "{} vs {s0}", g[0].score);
        assert_eq!((g[1].x, g[1].theta_deg), (320.0, class_to_angle(c1)));
        assert!((g[1].score - s1).abs() < 1e-5);
        // The paper's per-class decode ranks the single-bin ROI first instead and keeps the
        // overlapping ROI of another class.
        cfg.decode = RoiDecode::PerClass;
        let g = decode_grasps(&cfg, &proposals, &logits, &deltas, 640.0, 480.0, 10);
        assert_eq!(g[0].x, 320.0);
        assert!(g.iter().any(|x| x.x == 321.0));
    }

    #[test]
    fn per_class_nms_and_clipping() {
        let cfg = ModelConfig::paper().roi_head;
        let k = cfg.num_classes;
        // Two nearly identical ROIs: same class → one survives; different classes → both.
        let proposals = [
            BoxXyxy::new(600.0, 10.0, 700.0, 40.0), // crosses the right border: clipped to 640
            BoxXyxy::new(601.0, 10.0, 701.0, 40.0),
        ];
        let deltas = vec![0.0; 2 * 4 * k];
        let mut logits = planted_logits(k, 4, 8.0);
        logits.extend(planted_logits(k, 4, 7.0));
        let same = decode_grasps(&cfg, &proposals, &logits, &deltas, 640.0, 480.0, 10);
        assert_eq!(same.len(), 1);
        assert_eq!(
            (same[0].x, same[0].w, same[0].theta_deg),
            (620.0, 40.0, 40.0)
        );
        let mut logits = planted_logits(k, 4, 8.0);
        logits.extend(planted_logits(k, 5, 7.0));
        let diff = decode_grasps(&cfg, &proposals, &logits, &deltas, 640.0, 480.0, 10);
        assert_eq!(diff.len(), 2);
        assert_eq!((diff[0].theta_deg, diff[1].theta_deg), (40.0, 50.0));
    }

    #[test]
    fn uniform_logits_pass_a_low_threshold_and_nan_never_does() {
        let mut cfg = ModelConfig::paper().roi_head;
        let k = cfg.num_classes;
        let proposals = [BoxXyxy::new(10.0, 10.0, 50.0, 30.0)];
        let deltas = vec![0.0; 4 * k];
        // 1/19 ≈ 0.0526 > 0.05: all 18 classes survive (different classes never suppress).
        let g = decode_grasps(&cfg, &proposals, &vec![0.0; k], &deltas, 640.0, 480.0, 100);
        assert_eq!(g.len(), 18);
        cfg.score_threshold = 0.06;
        assert!(
            decode_grasps(&cfg, &proposals, &vec![0.0; k], &deltas, 640.0, 480.0, 100).is_empty()
        );
        let nan = vec![f32::NAN; k];
        assert!(decode_grasps(&cfg, &proposals, &nan, &deltas, 640.0, 480.0, 100).is_empty());
    }
}
