//! The paper's grasp metrics.
//!
//! - Jaccard index of two rotated rectangles = area(A ∩ B) / area(A ∪ B), with the intersection a
//!   convex polygon (parry2d's convex clipping) and areas by the shoelace formula.
//! - A predicted grasp is correct when its Jaccard with some ground-truth grasp of the sketched
//!   object is > 0.25 and their orientations differ by < 30° (modulo 180°).
//! - Per query (image, sketch), with the predictions ranked by score: P@k = correct among the top k
//!   / k (missing predictions count as wrong), R@k = 1 if any of the top k is correct. Both are
//!   averaged over queries, for k = 1, 3, 5, 10.

use crate::{Category, Scene};
use parry2d::math::Vector2;
use parry2d::transformation::{convex_hull, convex_polygons_intersection_points};
use serde::Serialize;
use sketchgrasp_model::grasp::{angle_difference_deg, Grasp};

pub const JACCARD_THRESHOLD: f32 = 0.25;
pub const ANGLE_THRESHOLD_DEG: f32 = 30.0;
/// The k of P@k and R@k.
pub const KS: [usize; 4] = [1, 3, 5, 10];

fn valid(g: &Grasp) -> bool {
    [g.x, g.y, g.w, g.h, g.theta_deg]
        .iter()
        .all(|v| v.is_finite())
        && g.w > 0.0
        && g.h > 0.0
}

fn shoelace(p: &[Vector2]) -> f32 {
    let n = p.len();
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (p[i], p[(i + 1) % n]);
        s += a.x * b.y - b.x * a.y;
    }
    s / 2.0
}

fn ccw_corners(g: &Grasp) -> Vec<Vector2> {
    let mut p: Vec<Vector2> = g
        .corners()
        .iter()
        .map(|c| Vector2::new(c[0], c[1]))
        .collect();
    if shoelace(&p) < 0.0 {
        p.reverse();
    }
    p
}

/// Rotated-rectangle Jaccard index in [0, 1]; 0 for degenerate rectangles.
pub fn jaccard(a: &Grasp, b: &Grasp) -> f32 {
    if !valid(a) || !valid(b) {
        return 0.0;
    }
    // Rectangles whose circumcircles do not meet cannot overlap.
    let ra = 0.5 * (a.w * a.w + a.h * a.h).sqrt();
    let rb = 0.5 * (b.w * b.w + b.h * b.h).sqrt();
    if (a.x - b.x).powi(2) + (a.y - b.y).powi(2) > (ra + rb).powi(2) {
        return 0.0;
    }
    let (pa, pb) = (ccw_corners(a), ccw_corners(b));
    let mut out = Vec::with_capacity(8);
    convex_polygons_intersection_points(&pa, &pb, &mut out);
    // parry may repeat vertices (identical inputs come back twice round): the hull of the
    // clipped points is the intersection polygon, once.
    let inter = if out.len() >= 3 {
        shoelace(&convex_hull(&out)).abs()
    } else {
        0.0
    };
    let union = a.w * a.h + b.w * b.h - inter;
    if union <= 0.0 {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0)
}

/// Naive reference: the Jaccard index by counting the points of an `n × n` lattice over both
/// rectangles' bounding box that fall inside each rectangle.
pub fn jaccard_reference(a: &Grasp, b: &Grasp, n: usize) -> f32 {
    let inside = |g: &Grasp, x: f32, y: f32| {
        let t = g.theta_deg.to_radians();
        let (ux, uy) = (t.cos(), -t.sin());
        let (dx, dy) = (x - g.x, y - g.y);
        let along = dx * ux + dy * uy;
        let across = -dx * uy + dy * ux;
        along.abs() <= g.w / 2.0 && across.abs() <= g.h / 2.0
    };
    let pts: Vec<[f32; 2]> = a.corners().into_iter().chain(b.corners()).collect();
    let x0 = pts.iter().map(|p| p[0]).fold(f32::MAX, f32::min);
    let x1 = pts.iter().map(|p| p[0]).fold(f32::MIN, f32::max);
    let y0 = pts.iter().map(|p| p[1]).fold(f32::MAX, f32::min);
    let y1 = pts.iter().map(|p| p[1]).fold(f32::MIN, f32::max);
    let (mut both, mut either) = (0u64, 0u64);
    for i in 0..n {
        for j in 0..n {
            let x = x0 + (x1 - x0) * (i as f32 + 0.5) / n as f32;
            let y = y0 + (y1 - y0) * (j as f32 + 0.5) / n as f32;
            let (ia, ib) = (inside(a, x, y), inside(b, x, y));
            both += (ia && ib) as u64;
            either += (ia || ib) as u64;
        }
    }
    if either == 0 {
        0.0
    } else {
        both as f32 / either as f32
    }
}

/// The paper's rule for one prediction against one ground-truth grasp.
pub fn grasp_matches(pred: &Grasp, gt: &Grasp) -> bool {
    angle_difference_deg(pred.theta_deg, gt.theta_deg) < ANGLE_THRESHOLD_DEG
        && jaccard(pred, gt) > JACCARD_THRESHOLD
}

/// Correct if it matches at least one ground-truth grasp in `gts`.
pub fn matches_any(pred: &Grasp, gts: &[Grasp]) -> bool {
    gts.iter().any(|g| grasp_matches(pred, g))
}

/// Whether `grasp` is a correct grasp of an object of `category` in `scene` (the simulated robot's
/// success criterion).
pub fn is_correct(grasp: &Grasp, scene: &Scene, category: Category) -> bool {
    scene
        .instances_of(category)
        .any(|inst| matches_any(grasp, &inst.grasps))
}

/// The category whose ground-truth grasps `pred` overlaps most (largest Jaccard), or `None` when it
/// overlaps no grasp at all: where a top grasp landed, for the sketch-grounding diagnostic.
pub fn landed_category<'a>(
    pred: &Grasp,
    by_category: impl IntoIterator<Item = (&'a Category, &'a Vec<Grasp>)>,
) -> Option<Category> {
    by_category
        .into_iter()
        .map(|(c, gts)| (*c, gts.iter().map(|t| jaccard(pred, t)).fold(0.0, f32::max)))
        .filter(|(_, j)| *j > 0.0)
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(c, _)| c)
}

/// Correctness of each ranked prediction (best first) against the sketched object's grasps.
pub fn ranked_correctness(ranked: &[Grasp], gts: &[Grasp]) -> Vec<bool> {
    ranked.iter().map(|p| matches_any(p, gts)).collect()
}

/// P@k and R@k averaged over queries, in [0, 1], for each k of [`KS`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Metrics {
    pub queries: usize,
    pub recall: [f64; 4],
    pub precision: [f64; 4],
}

impl Metrics {
    /// Aggregates per-query correctness lists (ranked, best first).
    pub fn from_queries(per_query: &[Vec<bool>]) -> Self {
        let mut recall = [0.0; 4];
        let mut precision = [0.0; 4];
        for q in per_query {
            for (i, &k) in KS.iter().enumerate() {
                let top = &q[..q.len().min(k)];
                let hits = top.iter().filter(|&&c| c).count();
                precision[i] += hits as f64 / k as f64;
                recall[i] += (hits > 0) as u8 as f64;
            }
        }
        let n = per_query.len().max(1) as f64;
        Self {
            queries: per_query.len(),
            recall: recall.map(|r| r / n),
            precision: precision.map(|p| p / n),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grasp_lands_on_the_category_it_overlaps_most() {
        let mut by = std::collections::BTreeMap::new();
        by.insert(Category::Cup, vec![g(10.0, 10.0, 10.0, 10.0, 0.0)]);
        by.insert(
            Category::Knife,
            vec![
                g(100.0, 10.0, 10.0, 10.0, 0.0),
                g(14.0, 10.0, 10.0, 10.0, 0.0),
            ],
        );
        // Jaccard 0.54 with the cup's grasp, 0.82 with the knife's second.
        assert_eq!(
            landed_category(&g(13.0, 10.0, 10.0, 10.0, 0.0), &by),
            Some(Category::Knife)
        );
        // 0.67 with the cup's, 0.25 with the knife's.
        assert_eq!(
            landed_category(&g(8.0, 10.0, 10.0, 10.0, 0.0), &by),
            Some(Category::Cup)
        );
        assert_eq!(landed_category(&g(50.0, 50.0, 10.0, 10.0, 0.0), &by), None);
    }

    fn g(x: f32, y: f32, w: f32, h: f32, t: f32) -> Grasp {
        Grasp {
            x,
            y,
            w,
            h,
            theta_deg: t,
            score: 1.0,
        }
    }

    #[test]
    fn jaccard_hand_computed_cases() {
        let a = g(10.0, 10.0, 4.0, 2.0, 30.0);
        assert!((jaccard(&a, &a) - 1.0).abs() < 1e-5);
        // Disjoint.
        assert_eq!(jaccard(&a, &g(100.0, 10.0, 4.0, 2.0, 30.0)), 0.0);
        // A 2×2 square and the same square rotated 45°: the intersection is a regular octagon of
        // area 8(√2 − 1), the union 8 − that.
        let sq = g(0.0, 0.0, 2.0, 2.0, 0.0);
        let rot = g(0.0, 0.0, 2.0, 2.0, 45.0);
        let oct = 8.0 * (2f32.sqrt() - 1.0);
        assert!((jaccard(&sq, &rot) - oct / (8.0 - oct)).abs() < 1e-4);
        // Containment: a 1×1 inside a 4×4 (areas 1 and 16).
        let small = g(0.5, 0.3, 1.0, 1.0, 0.0);
        let big = g(0.0, 0.0, 4.0, 4.0, 0.0);
        assert!((jaccard(&small, &big) - 1.0 / 16.0).abs() < 1e-5);
        assert!((jaccard(&big, &small) - 1.0 / 16.0).abs() < 1e-5);
        // Touching edges: zero-area intersection.
        assert!(jaccard(&g(0.0, 0.0, 2.0, 2.0, 0.0), &g(2.0, 0.0, 2.0, 2.0, 0.0)).abs() < 1e-5);
        // Half overlap: shift by half a width → 2/(8 − 2) = 1/3.
        let half = jaccard(&g(0.0, 0.0, 2.0, 2.0, 0.0), &g(1.0, 0.0, 2.0, 2.0, 0.0));
        assert!((half - 1.0 / 3.0).abs() < 1e-5);
        // Degenerate input never panics.
        assert_eq!(jaccard(&g(0.0, 0.0, 0.0, 2.0, 0.0), &sq), 0.0);
        assert_eq!(jaccard(&g(f32::NAN, 0.0, 1.0, 2.0, 0.0), &sq), 0.0);
    }

    #[test]
    fn jaccard_agrees_with_the_lattice_reference() {
        use proptest::prelude::*;
        let strat = (
            -10.0f32..10.0,
            -10.0f32..10.0,
            1.0f32..20.0,
            1.0f32..20.0,
            0.0f32..180.0,
        );
        proptest!(ProptestConfig::with_cases(200), |(a in strat.clone(), b in strat)| {
            let (ga, gb) = (g(a.0, a.1, a.2, a.3, a.4), g(b.0, b.1, b.2, b.3, b.4));
            let fast = jaccard(&ga, &gb);
            let slow = jaccard_reference(&ga, &gb, 300);
            prop_assert!((fast - slow).abs() < 0.02, "fast {} slow {}", fast, slow);
        });
    }

    #[test]
    fn correctness_rule_and_angle_wrap() {
        let gt = g(50.0, 50.0, 40.0, 20.0, 179.0);
        // 1° vs 179°: a 2° difference, so correct.
        assert!(grasp_matches(&g(50.0, 50.0, 40.0, 20.0, 1.0), &gt));
        // Same rectangle, 31° off: wrong even though Jaccard is large.
        let off = g(50.0, 50.0, 40.0, 20.0, 179.0 - 31.0);
        assert!(jaccard(&off, &gt) > JACCARD_THRESHOLD);
        assert!(!grasp_matches(&off, &gt));
        // Right angle, too far away (Jaccard ≤ 0.25).
        assert!(!grasp_matches(&g(80.0, 50.0, 40.0, 20.0, 179.0), &gt));
    }

    #[test]
    fn precision_and_recall_on_planted_queries() {
        // Query 1: hit at rank 2 of 3 predictions. Query 2: no hits. Query 3: hits at 1, 4, 5.
        let q = vec![
            vec![false, true, false],
            vec![false; 10],
            vec![true, false, false, true, true, false],
        ];
        let m = Metrics::from_queries(&q);
        assert_eq!(m.queries, 3);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(m.recall[0], 1.0 / 3.0)); // R@1
        assert!(close(m.recall[1], 2.0 / 3.0)); // R@3
        assert!(close(m.recall[3], 2.0 / 3.0)); // R@10
        assert!(close(m.precision[0], 1.0 / 3.0)); // P@1: (0 + 0 + 1) / 3
        assert!(close(m.precision[1], (1.0 / 3.0 + 0.0 + 1.0 / 3.0) / 3.0)); // P@3
        assert!(close(m.precision[2], (1.0 / 5.0 + 0.0 + 3.0 / 5.0) / 3.0)); // P@5
        assert!(close(m.precision[3], (1.0 / 10.0 + 0.0 + 3.0 / 10.0) / 3.0)); // P@10
    }

    #[test]
    fn ranked_predictions_against_ground_truth() {
        let gts = vec![
            g(10.0, 10.0, 20.0, 8.0, 90.0),
            g(60.0, 10.0, 20.0, 8.0, 0.0),
        ];
        let preds = vec![
            g(200.0, 200.0, 20.0, 8.0, 90.0),
            g(61.0, 11.0, 20.0, 8.0, 5.0),
            g(10.0, 10.0, 20.0, 8.0, 0.0),
        ];
        assert_eq!(ranked_correctness(&preds, &gts), vec![false, true, false]);
    }
}
