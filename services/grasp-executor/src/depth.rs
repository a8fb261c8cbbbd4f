//! Grasping without a depth sensor (`--depth plane`): the table plane from the hand-eye extrinsic
//! and a configured table height, the grasp point where the camera ray through the grasp's pixel
//! centre meets that plane raised by the sketched category's typical height.
//!
//! A folder of images or a webcam has no depth (`frame.has_depth == 0`). With `--depth auto` (the
//! default) such frames are planned on the plane and frames with depth exactly as before
//! ([`crate::plan::plan`]); `--depth frame` and `--depth plane` force one or the other.
//!
//! The base frame has z up: the table is the plane `z = --table-height` (metres), seen from the
//! camera at `--t-base-camera` (base ← camera). The grasp rectangle's centre pixel shows the
//! object's top at the grasp, so the ray through it is intersected with the table raised by the
//! category's typical top height ([`typical_grasp_height_m`]): the same point the depth path
//! deprojects (its robust depth is the object's top between the jaws), not a point lower down the
//! same ray, which would stand off the object by the height difference times the tangent of the
//! ray's angle (several centimetres for a cup at the image edge under a tilted camera). From that
//! centre the pose is built exactly as with depth ([`crate::plan::plan_on_plane`]): the approach
//! against the plane's normal, the opening from the rectangle's width on the plane through the
//! centre, the fingertips stopping the table clearance above the table.
//!
//! What is lost without depth: nothing measures the object, so the bare-table check is off, and
//! the finger collision check has no point cloud: the fingers are checked against the table plane
//! only ([`crate::plan::check_fingers_on_plane`]); a neighbour beside a jaw is not seen. The
//! height comes from the query's category (the sketch's word); an unknown or empty category uses
//! [`FALLBACK_GRASP_HEIGHT_M`].

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use sketchgrasp_ipc_types::Intrinsics;

use crate::table::Plane;

/// Where the executor takes a frame's grasp depth from.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DepthMode {
    /// The frame's depth when it has one (`has_depth`), the table plane otherwise.
    #[default]
    Auto,
    /// Always the frame's depth (frames without depth are rejected: no depth).
    Frame,
    /// Always the table plane, ignoring the frame's depth.
    Plane,
}

impl DepthMode {
    /// Does a frame whose header says `has_depth` plan on the table plane?
    pub fn uses_plane(self, has_depth: u32) -> bool {
        match self {
            DepthMode::Auto => has_depth == 0,
            DepthMode::Frame => false,
            DepthMode::Plane => true,
        }
    }
}

/// The table plane `z = table_height_m` of the base frame (z up) in the camera frame, its normal
/// towards the camera; `None` unless the camera is above it (and the numbers are finite).
pub fn table_plane_in_camera(
    t_base_from_camera: &Isometry3<f64>,
    table_height_m: f64,
) -> Option<Plane> {
    // n·p_base = h with n = base z; p_base = R·p_camera + t, so (Rᵀn)·p_camera + (t_z − h) = 0.
    let n = t_base_from_camera.rotation.inverse() * Vector3::z();
    let d = t_base_from_camera.translation.vector.z - table_height_m;
    (d.is_finite() && d > 0.0 && n.iter().all(|c| c.is_finite())).then(|| Plane {
        normal: Unit::new_normalize(n),
        d,
    })
}

/// Where the ray from the camera centre through pixel `(u, v)` meets `table` raised by
/// `raise_m` along its normal, camera frame; `None` when it does not meet it in front of the
/// camera (the raised plane at or above the camera, a ray parallel to it or pointing away).
pub fn ray_plane(
    k: &Intrinsics,
    u: f64,
    v: f64,
    table: &Plane,
    raise_m: f64,
) -> Option<Point3<f64>> {
    let ray = Vector3::new(
        (u - k.cx as f64) / k.fx as f64,
        (v - k.cy as f64) / k.fy as f64,
        1.0,
    );
    // n·(s·ray) + d = raise.
    let s = (raise_m - table.d) / table.normal.dot(&ray);
    (s.is_finite() && s > 0.0).then(|| Point3::from(ray * s))
}

/// Grasp height for a category the table below does not know (and an empty one): about the
/// median of the eight.
pub const FALLBACK_GRASP_HEIGHT_M: f64 = 0.030;

/// The typical height above the table of the object's top at a grasp, for the synthetic world's
/// eight categories, metres; [`FALLBACK_GRASP_HEIGHT_M`] for any other name.
///
/// The median height of the world's ground-truth grasp centres (on the object's top, 200 scenes,
/// rounded to the millimetre; the executor's tests check it), which follows from the object
/// models (`world/src/shapes/`): the top-surface height at the grasp axes an annotator marks.
///
/// | category | grasp axes (height there, mm) | height |
/// |---|---|---|
/// | apple | across the middle: 2·r·squash, r 35–41, squash 0.85–0.95 (60–78; the stem +6) | 70 mm |
/// | banana | across the tube: 0.85·2·r, r up to 16–19 (24–32) | 29 mm |
/// | cup | on the rim (h 90–100), on the handle (0.8·h), across the body (its floor, 6) | 91 mm |
/// | knife | across the handle: its height (12–18) | 15 mm |
/// | mouse | across the body at five places: h 32–38 times 0.75–1 along it (25–38) | 33 mm |
/// | screwdriver | across the handle (2·r, 28–32), on the shaft (17–20) | 29 mm |
/// | toothbrush | across the handle's ridge (4 + 7) | 11 mm |
/// | toothpaste | along the tube (14–30, lower towards the crimp), the cap (24–30) | 24 mm |
///
/// The cup's body grasps see its floor through the opening: no one height serves them and the
/// rim, and the plane mode puts them at the rim's height.
pub fn typical_grasp_height_m(category: &str) -> f64 {
    match category {
        "apple" => 0.070,
        "banana" => 0.029,
        "cup" => 0.091,
        "knife" => 0.015,
        "mouse" => 0.033,
        "screwdriver" => 0.029,
        "toothbrush" => 0.011,
        "toothpaste" => 0.024,
        _ => FALLBACK_GRASP_HEIGHT_M,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse_extrinsic;
    use crate::tests::k;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn ray_plane_matches_a_hand_computation() {
        // The default extrinsic: the camera 0.7 m above the base origin's (0.5, 0) point, looking
        // straight down (camera x = base x, camera y = base −y). Table at z = 0.
        let t = parse_extrinsic("0.5,0,0.7,1,0,0,0").unwrap();
        let table = table_plane_in_camera(&t, 0.0).unwrap();
        assert!((table.normal.into_inner() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!((table.d - 0.7).abs() < 1e-12);
        // Pixel (380, 300) with f = 600 around (320, 240): the ray (0.1, 0.1, 1). The plane raised
        // by 0.1 m is 0.6 m from the camera: (0.06, 0.06, 0.6) in the camera, (0.56, −0.06, 0.1) in
        // the base.
        let p = ray_plane(&k(), 380.0, 300.0, &table, 0.1).unwrap();
        assert!((p - Point3::new(0.06, 0.06, 0.6)).norm() < 1e-12, "{p}");
        let b = t * p;
        assert!((b - Point3::new(0.56, -0.06, 0.1)).norm() < 1e-12, "{b}");

        // A tilted camera (25° about its x axis, then 10° of yaw) over a table 0.3 m up: the
        // intersection in the base frame by hand, the line camera + s·(R·ray) meeting z = 0.3 +
        // 0.04, against the camera-frame computation.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians())
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), (180f64 + 25.0).to_radians());
        let t = Isometry3::from_parts(Translation3::new(0.4, 0.1, 1.05), rot);
        let table = table_plane_in_camera(&t, 0.3).unwrap();
        for (u, v) in [(320.0, 240.0), (17.5, 460.25), (633.0, 3.0)] {
            let p = t * ray_plane(&k(), u, v, &table, 0.04).unwrap();
            let dir = t.rotation * Vector3::new((u - 320.0) / 600.0, (v - 240.0) / 600.0, 1.0);
            let s = (0.34 - 1.05) / dir.z;
            let want = Point3::new(0.4 + s * dir.x, 0.1 + s * dir.y, 0.34);
            assert!((p - want).norm() < 1e-12, "({u}, {v}): {p} vs {want}");
        }

        // No intersection: the raised plane above the camera; a ray pointing away from the table
        // (a camera looking up from below it is no table at all).
        assert!(ray_plane(&k(), 320.0, 240.0, &table, 1.0).is_none());
        let sideways = Plane {
            normal: Unit::new_normalize(Vector3::new(0.0, -1.0, 0.0)),
            d: 0.5,
        };
        assert!(ray_plane(&k(), 320.0, 100.0, &sideways, 0.0).is_none());
        assert!(ray_plane(&k(), f64::NAN, 100.0, &sideways, 0.0).is_none());
        assert!(table_plane_in_camera(&parse_extrinsic("0,0,0.2,1,0,0,0").unwrap(), 0.5).is_none());
        assert!(table_plane_in_camera(&t, f64::NAN).is_none());
    }

    #[test]
    fn the_depth_mode_picks_the_plane_for_frames_without_depth() {
        assert!(DepthMode::Auto.uses_plane(0) && !DepthMode::Auto.uses_plane(1));
        assert!(!DepthMode::Frame.uses_plane(0) && !DepthMode::Frame.uses_plane(1));
        assert!(DepthMode::Plane.uses_plane(0) && DepthMode::Plane.uses_plane(1));
        assert_eq!(typical_grasp_height_m("cup"), 0.091);
        assert_eq!(typical_grasp_height_m(""), FALLBACK_GRASP_HEIGHT_M);
        assert_eq!(typical_grasp_height_m("giraffe"), FALLBACK_GRASP_HEIGHT_M);
    }
}
