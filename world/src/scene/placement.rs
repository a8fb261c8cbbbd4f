//! Where the objects stand: their poses on the table and the capsule test that keeps overlaps shallow.

use super::SceneConfig;
use crate::camera::{CameraPose, Intrinsics};
use crate::shapes::ObjectModel;
use crate::Category;
use rand::seq::SliceRandom;
use rand::Rng;

pub(super) struct Placed {
    pub(super) model: ObjectModel,
    pub(super) centre: [f32; 2],
    pub(super) yaw: f32,
}

impl Placed {
    pub(super) fn to_local(&self, x: f32, y: f32) -> [f32; 2] {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (x - self.centre[0], y - self.centre[1]);
        [c * dx + s * dy, -s * dx + c * dy]
    }
    pub(super) fn to_table(&self, u: f32, v: f32) -> [f32; 2] {
        let (s, c) = self.yaw.sin_cos();
        [
            self.centre[0] + c * u - s * v,
            self.centre[1] + s * u + c * v,
        ]
    }
    /// The footprint as a capsule: segment end points and radius.
    fn capsule(&self) -> ([f32; 2], [f32; 2], f32) {
        let [eu, ev] = self.model.half_extents();
        let half = (eu - ev).max(0.0);
        (self.to_table(-half, 0.0), self.to_table(half, 0.0), ev)
    }
}

fn segment_distance(a0: [f32; 2], a1: [f32; 2], b0: [f32; 2], b1: [f32; 2]) -> f32 {
    let point_seg = |p: [f32; 2], s0: [f32; 2], s1: [f32; 2]| {
        let d = [s1[0] - s0[0], s1[1] - s0[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let t = if len2 > 0.0 {
            (((p[0] - s0[0]) * d[0] + (p[1] - s0[1]) * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        ((p[0] - s0[0] - t * d[0]).powi(2) + (p[1] - s0[1] - t * d[1]).powi(2)).sqrt()
    };
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let intersect =
        cross(a0, a1, b0) * cross(a0, a1, b1) < 0.0 && cross(b0, b1, a0) * cross(b0, b1, a1) < 0.0;
    if intersect {
        return 0.0;
    }
    point_seg(a0, b0, b1)
        .min(point_seg(a1, b0, b1))
        .min(point_seg(b0, a0, a1))
        .min(point_seg(b1, a0, a1))
}

pub(super) fn place_objects(
    config: &SceneConfig,
    k: &Intrinsics,
    camera: &CameraPose,
    rng: &mut impl Rng,
) -> Vec<Placed> {
    let n = rng.random_range(config.min_objects..=config.max_objects);
    let mut cats = Category::ALL.to_vec();
    cats.shuffle(rng);
    let mut placed: Vec<Placed> = Vec::new();
    for &category in cats.iter().take(n) {
        let model = ObjectModel::random(category, rng);
        for _attempt in 0..30 {
            let u = rng.random_range(0.15..0.85) * k.width as f32;
            let v = rng.random_range(0.15..0.85) * k.height as f32;
            let Some(c) = camera.unproject_to_height(k, u, v, 0.0) else {
                continue;
            };
            let cand = Placed {
                model: model.clone(),
                centre: [c[0], c[1]],
                yaw: rng.random_range(0.0..std::f32::consts::TAU),
            };
            let (a0, a1, ra) = cand.capsule();
            // Shallow overlaps only: clutter, but every object stays recognisable.
            let ok = placed.iter().all(|p| {
                let (b0, b1, rb) = p.capsule();
                segment_distance(a0, a1, b0, b1) > 0.6 * (ra + rb)
            });
            if ok {
                placed.push(cand);
                break;
            }
        }
    }
    placed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_distance_reference_cases() {
        assert_eq!(
            segment_distance([0.0, 0.0], [2.0, 0.0], [1.0, -1.0], [1.0, 1.0]),
            0.0
        );
        assert!(
            (segment_distance([0.0, 0.0], [2.0, 0.0], [0.0, 3.0], [2.0, 3.0]) - 3.0).abs() < 1e-6
        );
        assert!(
            (segment_distance([0.0, 0.0], [1.0, 0.0], [4.0, 4.0], [4.0, 4.0]) - 5.0).abs() < 1e-6
        );
    }
}
