//! Axis-aligned boxes, the R-CNN delta coding and greedy non-maximum suppression.
//!
//! Boxes are `(x1, y1, x2, y2)` in input pixels, continuous (width = `x2 − x1`, no +1), as
//! `sketchgrasp_model::config` fixes. The delta coding is torchvision's `BoxCoder`:
//!
//! ```text
//! dx = wx·(gx − ax)/aw   dy = wy·(gy − ay)/ah   dw = ww·ln(gw/aw)   dh = wh·ln(gh/ah)
//! ```
//!
//! with `(ax, ay)` the centre and `(aw, ah)` the size of the reference box; on decode `dw`, `dh` are
//! divided by their weights and clamped at ln(1000/16) so that an untrained network cannot overflow.

/// Largest log-scale change a decoded delta may apply (torchvision's `bbox_xform_clip`).
pub const DELTA_CLAMP: f32 = 4.135_166_5; // ln(1000 / 16)

/// An axis-aligned box `(x1, y1, x2, y2)` in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct BoxXyxy {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
}

impl BoxXyxy {
    pub const fn new(x1: f32, y1: f32, x2: f32, y2: f32) -> Self {
        Self { x1, y1, x2, y2 }
    }
    pub fn from_centre(cx: f32, cy: f32, w: f32, h: f32) -> Self {
        Self::new(cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h)
    }
    pub fn width(&self) -> f32 {
        self.x2 - self.x1
    }
    pub fn height(&self) -> f32 {
        self.y2 - self.y1
    }
    pub fn centre(&self) -> (f32, f32) {
        (self.x1 + 0.5 * self.width(), self.y1 + 0.5 * self.height())
    }
    pub fn area(&self) -> f32 {
        self.width().max(0.0) * self.height().max(0.0)
    }
    /// The box clipped to `[0, width] × [0, height]` (torchvision's `clip_boxes_to_image`).
    pub fn clip(&self, width: f32, height: f32) -> Self {
        Self::new(
            self.x1.clamp(0.0, width),
            self.y1.clamp(0.0, height),
            self.x2.clamp(0.0, width),
            self.y2.clamp(0.0, height),
        )
    }
    /// Intersection over union; 0 when both boxes are empty.
    pub fn iou(&self, other: &Self) -> f32 {
        let iw = (self.x2.min(other.x2) - self.x1.max(other.x1)).max(0.0);
        let ih = (self.y2.min(other.y2) - self.y1.max(other.y1)).max(0.0);
        let inter = iw * ih;
        let union = self.area() + other.area() - inter;
        if union > 0.0 {
            inter / union
        } else {
            0.0
        }
    }
    pub fn is_finite(&self) -> bool {
        self.x1.is_finite() && self.y1.is_finite() && self.x2.is_finite() && self.y2.is_finite()
    }
}

/// The deltas that turn `reference` into `target` (weights as in the config's `box_weights`).
pub fn encode(reference: &BoxXyxy, target: &BoxXyxy, weights: [f32; 4]) -> [f32; 4] {
    let (ax, ay) = reference.centre();
    let (aw, ah) = (reference.width(), reference.height());
    let (gx, gy) = target.centre();
    let (gw, gh) = (target.width(), target.height());
    [
        weights[0] * (gx - ax) / aw,
        weights[1] * (gy - ay) / ah,
        weights[2] * (gw / aw).ln(),
        weights[3] * (gh / ah).ln(),
    ]
}

/// Applies `deltas` to `reference` (the inverse of [`encode`], up to the log-scale clamp).
pub fn decode(reference: &BoxXyxy, deltas: [f32; 4], weights: [f32; 4]) -> BoxXyxy {
    let (ax, ay) = reference.centre();
    let (aw, ah) = (reference.width(), reference.height());
    let dx = deltas[0] / weights[0];
    let dy = deltas[1] / weights[1];
    let dw = (deltas[2] / weights[2]).min(DELTA_CLAMP);
    let dh = (deltas[3] / weights[3]).min(DELTA_CLAMP);
    BoxXyxy::from_centre(dx * aw + ax, dy * ah + ay, dw.exp() * aw, dh.exp() * ah)
}

/// Greedy NMS: indices of the kept boxes in descending score order, at most `max_keep`.
///
/// Ties in score keep the lower index first (a stable sort), so the result is deterministic. Stopping
/// at `max_keep` is exact: which boxes greedy NMS keeps first depends only on higher-scored boxes.
/// A box suppresses another when their IoU is strictly greater than `threshold` (torchvision).
pub fn nms(boxes: &[BoxXyxy], scores: &[f32], threshold: f32, max_keep: usize) -> Vec<usize> {
    debug_assert_eq!(boxes.len(), scores.len());
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    // Coordinates in rank order, one array each, so that the suppression sweep below runs over
    // contiguous lanes (the paper's RPN sweeps 6000 boxes for each of its 300 kept ones).
    let coord =
        |f: fn(&BoxXyxy) -> f32| -> Vec<f32> { order.iter().map(|&i| f(&boxes[i])).collect() };
    let (x1, y1, x2, y2) = (
        coord(|b| b.x1),
        coord(|b| b.y1),
        coord(|b| b.x2),
        coord(|b| b.y2),
    );
    let areas = coord(BoxXyxy::area);
    let mut alive = vec![true; order.len()];
    let mut keep = Vec::with_capacity(max_keep.min(boxes.len()));
    for rank in 0..order.len() {
        if keep.len() >= max_keep {
            break;
        }
        if !alive[rank] {
            continue;
        }
        keep.push(order[rank]);
        let (bx1, by1, bx2, by2, ba) = (x1[rank], y1[rank], x2[rank], y2[rank], areas[rank]);
        let rest = rank + 1..order.len();
        let lanes = x1[rest.clone()]
            .iter()
            .zip(&y1[rest.clone()])
            .zip(&x2[rest.clone()]);
        let lanes = lanes.zip(&y2[rest.clone()]).zip(&areas[rest.clone()]);
        for (((((&jx1, &jy1), &jx2), &jy2), &ja), a) in lanes.zip(&mut alive[rest]) {
            let iw = (bx2.min(jx2) - bx1.max(jx1)).max(0.0);
            let ih = (by2.min(jy2) - by1.max(jy1)).max(0.0);
            let inter = iw * ih;
            let union = ba + ja - inter;
            *a &= !(union > 0.0 && inter / union > threshold);
        }
    }
    keep
}

/// The literal definition of greedy NMS, for tests: repeatedly take the best remaining box and drop
/// every remaining box that overlaps it by more than `threshold`.
pub fn nms_reference(boxes: &[BoxXyxy], scores: &[f32], threshold: f32) -> Vec<usize> {
    let mut remaining: Vec<usize> = (0..boxes.len()).collect();
    let mut keep = Vec::new();
    while !remaining.is_empty() {
        let mut best = 0;
        for k in 1..remaining.len() {
            // Strictly greater: on ties the lower index (earlier in `remaining`) wins.
            if scores[remaining[k]] > scores[remaining[best]] {
                best = k;
            }
        }
        let i = remaining.remove(best);
        keep.push(i);
        remaining.retain(|&j| boxes[i].iou(&boxes[j]) <= threshold);
    }
    keep
}

/// NMS applied independently per class label (torchvision's `batched_nms`): boxes of different
/// classes never suppress each other. Returns kept indices in descending score order.
pub fn batched_nms(
    boxes: &[BoxXyxy],
    scores: &[f32],
    labels: &[usize],
    threshold: f32,
) -> Vec<usize> {
    let mut by_label: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (i, &l) in labels.iter().enumerate() {
        by_label.entry(l).or_default().push(i);
    }
    let mut keep = Vec::new();
    for members in by_label.values() {
        let b: Vec<BoxXyxy> = members.iter().map(|&i| boxes[i]).collect();
        let s: Vec<f32> = members.iter().map(|&i| scores[i]).collect();
        keep.extend(
            nms(&b, &s, threshold, usize::MAX)
                .into_iter()
                .map(|k| members[k]),
        );
    }
    keep.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_box(rng: &mut impl Rng) -> BoxXyxy {
        let cx = rng.random_range(0.0..100.0);
        let cy = rng.random_range(0.0..100.0);
        BoxXyxy::from_centre(
            cx,
            cy,
            rng.random_range(1.0..40.0),
            rng.random_range(1.0..40.0),
        )
    }

    #[test]
    fn delta_round_trip() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for weights in [[1.0; 4], [10.0, 10.0, 5.0, 5.0]] {
            for _ in 0..500 {
                let a = random_box(&mut rng);
                let g = random_box(&mut rng);
                let d = encode(&a, &g, weights);
                let back = decode(&a, d, weights);
                for (p, q) in [
                    (back.x1, g.x1),
                    (back.y1, g.y1),
                    (back.x2, g.x2),
                    (back.y2, g.y2),
                ] {
                    assert!((p - q).abs() < 1e-3, "{back:?} vs {g:?}");
                }
            }
        }
    }

    #[test]
    fn hand_computed_deltas() {
        let a = BoxXyxy::new(0.0, 0.0, 10.0, 20.0);
        let g = BoxXyxy::new(5.0, 0.0, 25.0, 20.0);
        let d = encode(&a, &g, [1.0; 4]);
        // Centres 5 → 15 over width 10; width doubles; height unchanged.
        assert!((d[0] - 1.0).abs() < 1e-6 && d[1].abs() < 1e-6);
        assert!((d[2] - 2f32.ln()).abs() < 1e-6 && d[3].abs() < 1e-6);
        let d = encode(&a, &g, [10.0, 10.0, 5.0, 5.0]);
        assert!((d[0] - 10.0).abs() < 1e-5 && (d[2] - 5.0 * 2f32.ln()).abs() < 1e-5);
    }

    #[test]
    fn decode_clamps_huge_scales() {
        let a = BoxXyxy::new(0.0, 0.0, 16.0, 16.0);
        let b = decode(&a, [0.0, 0.0, 100.0, 100.0], [1.0; 4]);
        assert!(b.is_finite());
        assert!((b.width() - 1000.0).abs() < 0.1, "{}", b.width());
    }

    #[test]
    fn clip_and_iou_by_hand() {
        let b = BoxXyxy::new(-5.0, 3.0, 700.0, 500.0).clip(640.0, 480.0);
        assert_eq!(b, BoxXyxy::new(0.0, 3.0, 640.0, 480.0));
        let p = BoxXyxy::new(0.0, 0.0, 10.0, 10.0);
        let q = BoxXyxy::new(5.0, 0.0, 15.0, 10.0);
        assert!((p.iou(&q) - 50.0 / 150.0).abs() < 1e-6);
        assert_eq!(p.iou(&BoxXyxy::new(20.0, 20.0, 30.0, 30.0)), 0.0);
        assert_eq!(BoxXyxy::default().iou(&BoxXyxy::default()), 0.0);
    }

    #[test]
    fn nms_on_planted_boxes() {
        // Two clusters plus a loner; inside each cluster the best-scored box must survive.
        let boxes = [
            BoxXyxy::new(0.0, 0.0, 10.0, 10.0),    // 0: cluster A, 0.6
            BoxXyxy::new(1.0, 1.0, 11.0, 11.0),    // 1: cluster A, 0.9 (IoU with 0 = 0.68)
            BoxXyxy::new(50.0, 50.0, 60.0, 60.0),  // 2: cluster B, 0.8
            BoxXyxy::new(50.0, 51.0, 60.0, 61.0),  // 3: cluster B, 0.7 (IoU 0.82)
            BoxXyxy::new(100.0, 0.0, 110.0, 10.0), // 4: alone, 0.1
            BoxXyxy::new(5.0, 0.0, 15.0, 10.0),    // 5: IoU 1/3 with 0, 0.5
        ];
        let scores = [0.6, 0.9, 0.8, 0.7, 0.1, 0.5];
        assert_eq!(nms(&boxes, &scores, 0.5, usize::MAX), vec![1, 2, 5, 4]);
        assert_eq!(nms(&boxes, &scores, 0.7, usize::MAX), vec![1, 2, 0, 5, 4]);
        assert_eq!(nms(&boxes, &scores, 0.5, 2), vec![1, 2]);
        assert_eq!(nms_reference(&boxes, &scores, 0.5), vec![1, 2, 5, 4]);
        // Per class, box 3 no longer competes with box 2.
        let labels = [1, 1, 1, 2, 1, 1];
        assert_eq!(
            batched_nms(&boxes, &scores, &labels, 0.5),
            vec![1, 2, 3, 5, 4]
        );
    }

    #[test]
    fn nms_matches_reference_on_random_boxes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for trial in 0..40 {
            let n = rng.random_range(0..120);
            let boxes: Vec<BoxXyxy> = (0..n).map(|_| random_box(&mut rng)).collect();
            // Some repeated scores to exercise the tie rule.
            let scores: Vec<f32> = (0..n)
                .map(|_| (rng.random_range(0..20) as f32) / 20.0)
                .collect();
            let t = [0.3, 0.5, 0.7][trial % 3];
            let reference = nms_reference(&boxes, &scores, t);
            assert_eq!(nms(&boxes, &scores, t, usize::MAX), reference);
            let k = rng.random_range(0..10);
            assert_eq!(
                nms(&boxes, &scores, t, k),
                reference[..k.min(reference.len())]
            );
        }
    }
}
