//! Finger collision against the depth point cloud (DESIGN §7), with parry3d.
//!
//! Each finger of the parallel gripper is a cuboid at a jaw tip: in the tool frame (x closing, y
//! along the jaw, z along the approach) finger ± spans `x ∈ ±[w/2, w/2 + thickness]`,
//! `y ∈ ±depth/2` and `z ∈ [tip − length, tip]`, where `w` is the planned opening and `tip` how
//! far the fingertips reach past the grasp point. A cloud point inside a finger box, or within
//! `margin` of it, is a collision; points between the jaws (`|x| < w/2`) are the object being
//! grasped and are ignored. Only pixels inside the image footprint of the (dilated) boxes are
//! deprojected: a point in a box projects into the box's footprint, so nothing is missed.
//!
//! The cloud is 2.5-D: an obstacle is seen by its visible surface only, so one taller than the
//! finger length above the fingertips is not caught here (the gripper body is not modelled).
//!
//! parry3d 0.31 works in f32 glam types; poses are converted from nalgebra at the boundary.

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::math::{Pose, Rotation, Vector};
use parry3d::query::PointQuery;
use parry3d::shape::Cuboid;
use sketchgrasp_ipc_types::Intrinsics;

use crate::table::deproject_pixel;

/// The gripper's fingers and the collision tolerance; defaults fit an 85 mm parallel gripper
/// (Robotiq 2F-85-like pads).
#[derive(Clone, Debug, PartialEq)]
pub struct FingerConfig {
    /// Along the closing axis.
    pub thickness_m: f64,
    /// Along the jaw (the grasp rectangle's `h` direction).
    pub depth_m: f64,
    /// Along the approach, from the fingertip back towards the palm.
    pub length_m: f64,
    /// How far the fingertips go past the grasp point (the object's top) along the approach.
    pub insertion_m: f64,
    /// With a table plane, the fingertips stop this far above it (≈ 4σ of the depth noise).
    pub table_clearance_m: f64,
    /// Points closer than this to a finger box collide.
    pub margin_m: f64,
    /// Colliding points needed to reject: isolated depth speckles do not block a grasp.
    pub min_points: usize,
}

impl Default for FingerConfig {
    fn default() -> Self {
        Self {
            thickness_m: 0.010,
            depth_m: 0.020,
            length_m: 0.050,
            insertion_m: 0.015,
            table_clearance_m: 0.008,
            margin_m: 0.003,
            min_points: 3,
        }
    }
}

/// One finger: a box with its pose in the camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerBox {
    pub t_camera_from_box: Isometry3<f64>,
    pub half_extents: Vector3<f64>,
}

/// nalgebra (f64) → parry/glam (f32).
pub fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let q = iso.rotation;
    let t = iso.translation.vector;
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32),
    )
}

fn to_vector(p: &Point3<f64>) -> Vector {
    Vector::new(p.x as f32, p.y as f32, p.z as f32)
}

/// The two finger boxes (−x jaw first) of a tool pose with opening `width_m` whose fingertips
/// reach `tip_m` past the tool origin.
pub fn finger_boxes(
    t_camera_from_tool: &Isometry3<f64>,
    width_m: f64,
    tip_m: f64,
    cfg: &FingerConfig,
) -> [FingerBox; 2] {
    let half = Vector3::new(cfg.thickness_m, cfg.depth_m, cfg.length_m) / 2.0;
    let x = width_m / 2.0 + half.x;
    let z = tip_m - half.z;
    [-x, x].map(|xs| FingerBox {
        t_camera_from_box: t_camera_from_tool * Isometry3::translation(xs, 0.0, z),
        half_extents: half,
    })
}

/// A finger box in parry form, for many point queries.
pub struct FingerShape {
    cuboid: Cuboid,
    pose: Pose,
    aabb: Aabb,
    margin: f32,
}

impl FingerShape {
    pub fn new(b: &FingerBox, margin_m: f64) -> Self {
        let h = b.half_extents;
        let cuboid = Cuboid::new(Vector::new(h.x as f32, h.y as f32, h.z as f32));
        let pose = to_pose(&b.t_camera_from_box);
        let margin = margin_m as f32;
        let aabb = cuboid.aabb(&pose).loosened(margin);
        Self {
            cuboid,
            pose,
            aabb,
            margin,
        }
    }

    /// Is `p` (camera frame) inside the box or within the margin of it?
    pub fn near(&self, p: &Point3<f64>) -> bool {
        let v = to_vector(p);
        self.aabb.contains_local_point(v)
            && self.cuboid.distance_to_point(&self.pose, v, true) <= self.margin
    }
}

/// Colliding cloud points per finger (−x jaw first) for a tool pose on a depth frame.
#[allow(clippy::too_many_arguments)]
pub fn finger_collisions(
    t_camera_from_tool: &Isometry3<f64>,
    width_m: f64,
    tip_m: f64,
    depth_mm: &[u16],
    width: usize,
    height: usize,
    k: &Intrinsics,
    cfg: &FingerConfig,
) -> [usize; 2] {
    let boxes = finger_boxes(t_camera_from_tool, width_m, tip_m, cfg);
    let mut hits = [0usize; 2];
    if depth_mm.len() < width * height {
        return hits;
    }
    let inv_tool = t_camera_from_tool.inverse();
    for (f, b) in boxes.iter().enumerate() {
        let shape = FingerShape::new(b, cfg.margin_m);
        let Some([i0, j0, i1, j1]) = footprint(b, cfg.margin_m, k, width, height) else {
            continue;
        };
        for j in j0..j1 {
            for i in i0..i1 {
                let d = depth_mm[j * width + i];
                if d == 0 {
                    continue;
                }
                let p = deproject_pixel(k, i, j, d as f64 / 1000.0);
                if (inv_tool * p).x.abs() < width_m / 2.0 {
                    continue; // between the jaws: the object
                }
                if shape.near(&p) {
                    hits[f] += 1;
                }
            }
        }
    }
    hits
}

/// Pixel range `[i0, j0, i1, j1)` covering the projection of the box dilated by `margin`; the
/// whole image when a corner is at or behind the camera plane; `None` when off the image.
fn footprint(
    b: &FingerBox,
    margin: f64,
    k: &Intrinsics,
    width: usize,
    height: usize,
) -> Option<[usize; 4]> {
    let h = b.half_extents.add_scalar(margin);
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for c in 0..8 {
        let s = |bit: usize| if c & bit != 0 { 1.0 } else { -1.0 };
        let p = b.t_camera_from_box * Point3::new(s(1) * h.x, s(2) * h.y, s(4) * h.z);
        if p.z <= 1e-3 {
            return Some([0, 0, width, height]);
        }
        let (u, v) = (
            k.fx as f64 * p.x / p.z + k.cx as f64,
            k.fy as f64 * p.y / p.z + k.cy as f64,
        );
        (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
    }
    // Pixel (i, j) is sampled at its centre (i + 0.5, j + 0.5).
    let lo = |x: f64, n: usize| (x - 0.5).ceil().clamp(0.0, n as f64) as usize;
    let hi = |x: f64, n: usize| ((x - 0.5).floor() + 1.0).clamp(0.0, n as f64) as usize;
    let r = [lo(u0, width), lo(v0, height), hi(u1, width), hi(v1, height)];
    (r[0] < r[2] && r[1] < r[3]).then_some(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use proptest::prelude::*;
    use std::f64::consts::FRAC_PI_2;

    /// Naive reference: distance from the box in its own frame, f64, no parry.
    fn naive_near(b: &FingerBox, margin: f64, p: &Point3<f64>) -> bool {
        let l = b.t_camera_from_box.inverse_transform_point(p);
        let e = (l.coords.abs() - b.half_extents).map(|x| x.max(0.0));
        e.norm() <= margin
    }

    fn naive_distance(b: &FingerBox, p: &Point3<f64>) -> f64 {
        let l = b.t_camera_from_box.inverse_transform_point(p);
        (l.coords.abs() - b.half_extents).map(|x| x.max(0.0)).norm()
    }

    use crate::tests::k;

    /// Camera looking straight down at a table 0.7 m away; the tool 3 cm above the table (on a
    /// 3 cm object), approach = camera z, closing = camera x.
    fn tool() -> Isometry3<f64> {
        Isometry3::translation(0.0, 0.0, 0.67)
    }

    /// Depth of a table at 0.7 m plus a 6 cm block (the object) between the jaws.
    fn scene() -> (Vec<u16>, usize, usize) {
        let (w, h) = (640, 480);
        let mut d = vec![700u16; w * h];
        // The object: 4 cm wide (x), 2 cm deep (y), top at 0.67 m; at 0.67 m, 1 cm ≈ 9 px.
        for j in 0..h {
            for i in 0..w {
                let p = deproject_pixel(&k(), i, j, 0.67);
                if p.x.abs() < 0.02 && p.y.abs() < 0.01 {
                    d[j * w + i] = 670;
                }
            }
        }
        (d, w, h)
    }

    #[test]
    fn free_space_is_accepted_and_a_wall_beside_a_jaw_is_rejected() {
        let cfg = FingerConfig::default();
        let (mut d, w, h) = scene();
        // Opening 6 cm around a 4 cm object; fingertips 1.5 cm down, 1.5 cm above the table.
        let free = finger_collisions(&tool(), 0.06, 0.015, &d, w, h, &k(), &cfg);
        assert_eq!(free, [0, 0]);
        // Too tight an opening: the object itself sits under both fingers.
        let tight = finger_collisions(&tool(), 0.03, 0.015, &d, w, h, &k(), &cfg);
        assert!(tight[0] > 10 && tight[1] > 10, "{tight:?}");
        // Fingertips driven into the table.
        let deep = finger_collisions(&tool(), 0.06, 0.035, &d, w, h, &k(), &cfg);
        assert!(deep[0] > 10 && deep[1] > 10, "{deep:?}");
        // A neighbour 6 cm tall just outside the +x jaw (x from 3.6 to 5 cm): its top lies in
        // that finger's sweep.
        for j in 0..h {
            for i in 0..w {
                let p = deproject_pixel(&k(), i, j, 0.64);
                if p.x > 0.036 && p.x < 0.05 {
                    d[j * w + i] = 640;
                }
            }
        }
        let wall = finger_collisions(&tool(), 0.06, 0.015, &d, w, h, &k(), &cfg);
        assert_eq!(wall[0], 0, "{wall:?}");
        assert!(wall[1] > 10, "{wall:?}");
        // Turned 90° (closing along camera y), the fingers clear both the wall and the object.
        let turned = tool() * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2);
        let rot = finger_collisions(&turned, 0.06, 0.015, &d, w, h, &k(), &cfg);
        assert_eq!(rot, [0, 0]);
    }

    #[test]
    fn the_cloud_scan_matches_a_naive_scan_of_every_pixel() {
        let cfg = FingerConfig::default();
        let (d, w, h) = scene();
        let poses = [
            tool(),
            Isometry3::from_parts(
                Translation3::new(0.01, -0.02, 0.665),
                UnitQuaternion::from_euler_angles(0.2, -0.1, 0.7),
            ),
        ];
        for t in poses {
            for (wm, tip) in [(0.06, 0.015), (0.03, 0.02), (0.05, 0.04)] {
                let fast = finger_collisions(&t, wm, tip, &d, w, h, &k(), &cfg);
                let boxes = finger_boxes(&t, wm, tip, &cfg);
                let mut slow = [0usize; 2];
                for j in 0..h {
                    for i in 0..w {
                        let p = deproject_pixel(&k(), i, j, d[j * w + i] as f64 / 1000.0);
                        if (t.inverse() * p).x.abs() < wm / 2.0 {
                            continue;
                        }
                        for f in 0..2 {
                            if naive_near(&boxes[f], cfg.margin_m, &p) {
                                slow[f] += 1;
                            }
                        }
                    }
                }
                assert_eq!(fast, slow, "pose {t} width {wm} tip {tip}");
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn parry_agrees_with_the_naive_point_in_box(
            t in prop::array::uniform3(-0.2f64..0.2),
            r in prop::array::uniform3(-3.2f64..3.2),
            half in prop::array::uniform3(0.002f64..0.05),
            pts in prop::collection::vec(prop::array::uniform3(-0.1f64..0.1), 64),
            margin in 0.0f64..0.01,
        ) {
            let b = FingerBox {
                t_camera_from_box: Isometry3::from_parts(
                    Translation3::new(t[0], t[1], t[2] + 0.7),
                    UnitQuaternion::from_euler_angles(r[0], r[1], r[2]),
                ),
                half_extents: Vector3::from(half),
            };
            let shape = FingerShape::new(&b, margin);
            for p in pts {
                let p = b.t_camera_from_box * Point3::from(Vector3::from(p));
                // f32 in parry: skip points within 1 µm of the dilated surface.
                if (naive_distance(&b, &p) - margin).abs() < 1e-6 {
                    continue;
                }
                prop_assert_eq!(shape.near(&p), naive_near(&b, margin, &p), "{}", p);
            }
        }
    }
}
