//! From an image grasp to a 3D pose (DESIGN §7).
//!
//! With pinhole intrinsics `K` and a robust depth `Z` (the nearest third of the valid depth
//! inside the rectangle: the object's top, not the table around it), a pixel `(u, v)`
//! deprojects to `((u − cx)·Z/fx, (v − cy)·Z/fy, Z)` in the camera frame (OpenCV: x right,
//! y down, z along the optical axis). The jaw tips are the centre ± w/2 along the closing axis
//! (θ counter-clockwise on screen, so image direction `(cos θ, −sin θ)`), deprojected onto the
//! plane through the centre perpendicular to the approach (parallel to the table); the width in
//! metres is their distance (≈ w·Z/fx).
//!
//! The tool frame has z along the approach and x along the closing axis (projected
//! perpendicular to the approach). The approach is against the table normal when a table
//! plane was fitted ([`crate::table`]), otherwise the optical axis ([`ApproachSource`]). With a
//! table, the fingertips reach [`FingerConfig::insertion_m`] past the grasp point but stop
//! [`FingerConfig::table_clearance_m`] above the table. `base ← camera` is the hand-eye
//! extrinsic; the pre-grasp pose backs off along the approach.
//!
//! Without depth ([`plan_on_plane`], [`crate::depth`]) the centre is where the ray through the
//! centre pixel meets the configured table plane raised by the category's typical height; the
//! opening, the tool frame and the fingertips follow from it as above.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sketchgrasp_ipc_types::{GraspRect, Intrinsics};

use crate::collision::{finger_boxes, finger_collisions, FingerConfig};
use crate::table::Plane;

/// Why a grasp cannot be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("no valid depth inside the grasp rectangle at ({x:.1}, {y:.1})")]
    NoDepth { x: f32, y: f32 },
    #[error("the grasp needs an opening of {width_m:.3} m, the gripper opens {max_m:.3} m")]
    TooWide { width_m: f64, max_m: f64 },
    #[error("invalid intrinsics: {0:?}")]
    BadIntrinsics(Intrinsics),
    #[error("the fingers collide with the depth cloud ({0:?} points near the −x and +x finger)")]
    FingerCollision([usize; 2]),
    #[error(
        "nothing to grasp: the grasp rectangle stands {height_mm:.1} mm above the table (at least {min_mm:.1} mm)"
    )]
    OnTable { height_mm: f64, min_mm: f64 },
    #[error(
        "no depth, and the ray through ({x:.1}, {y:.1}) does not meet the table plane raised by {height_mm:.0} mm in front of the camera"
    )]
    MissesTable { x: f32, y: f32, height_mm: f64 },
    #[error("a finger comes {height_mm:.1} mm above the table plane (at least {margin_mm:.1} mm)")]
    TableCollision { height_mm: f64, margin_mm: f64 },
    #[error(
        "no depth, and the camera is not above the table plane (--t-base-camera, --table-height)"
    )]
    NoTablePlane,
}

/// Which direction the gripper approaches along.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ApproachSource {
    /// Against the fitted table normal.
    TableNormal,
    /// Along the camera's optical axis (no table plane).
    OpticalAxis,
}

impl std::fmt::Display for ApproachSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::TableNormal => "table normal",
            Self::OpticalAxis => "optical axis",
        })
    }
}

/// The executor's geometry settings.
#[derive(Clone, Debug)]
pub struct PlannerConfig {
    pub t_base_from_camera: Isometry3<f64>,
    pub pre_grasp_offset_m: f64,
    pub gripper_max_opening_m: f64,
    /// With a table plane, a rectangle whose middle stands lower than this above it is the bare
    /// table ([`top_height_m`]).
    pub min_object_height_m: f64,
    /// The table surface's z in the base frame (base z up), for planning without depth
    /// ([`crate::depth`]).
    pub table_height_m: f64,
    pub fingers: FingerConfig,
}

impl Default for PlannerConfig {
    /// A camera 0.7 m above the base origin's table point, looking straight down (camera z =
    /// base −z, camera x = base x).
    fn default() -> Self {
        Self {
            t_base_from_camera: Isometry3::from_parts(
                Translation3::new(0.5, 0.0, 0.7),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            ),
            pre_grasp_offset_m: 0.10,
            gripper_max_opening_m: 0.085,
            // Between the jaws, real grasps stand ≥ 6.7 mm and the bare table ≤ 4.1 mm (sensor
            // noise σ ≈ 2 mm at 0.7 m), measured by the executor's tests at 320 × 240.
            min_object_height_m: 0.005,
            // The synthetic world's table under the default extrinsic (its middle camera height,
            // 0.7 m, untilted; the world draws 0.6–0.8 m and 0–15°).
            table_height_m: 0.0,
            fingers: FingerConfig::default(),
        }
    }
}

/// A planned grasp, in the base frame (and the camera frame, for the collision check).
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedGrasp {
    pub t_base_from_tool: Isometry3<f64>,
    pub t_camera_from_tool: Isometry3<f64>,
    pub pre_grasp_base_m: Point3<f64>,
    pub approach_base: Vector3<f64>,
    pub approach_source: ApproachSource,
    pub width_m: f64,
    /// The robust depth of the grasp point, metres.
    pub depth_m: f64,
    /// How far the fingertips go past the tool origin along the approach.
    pub tip_m: f64,
}

/// Openings measured up to this fraction over the gripper's limit are taken as the limit: the
/// measured opening has about 1 % error at 320 × 240.
const OPENING_TOLERANCE: f64 = 0.03;

/// The part of the opening sampled for the grasp point's depth and height.
const MIDDLE_FRACTION: f32 = 0.5;

/// The valid (non-zero) depth samples on a 9 × 9 grid over the middle of the rotated rectangle
/// along its closing axis (between the jaws: the object, not the clearance beside it) and its
/// whole length along the jaws: pixel and mm.
fn rect_samples(
    g: &GraspRect,
    depth_mm: &[u16],
    width: usize,
    height: usize,
) -> Vec<(f32, f32, u16)> {
    let t = g.theta_deg.to_radians();
    let (ux, uy) = (t.cos(), -t.sin());
    let (vx, vy) = (-uy, ux);
    let mut samples = Vec::new();
    let n = 9;
    for i in 0..n {
        for j in 0..n {
            let a = (i as f32 / (n - 1) as f32 - 0.5) * g.w * MIDDLE_FRACTION;
            let b = (j as f32 / (n - 1) as f32 - 0.5) * g.h;
            let (x, y) = (g.x + a * ux + b * vx, g.y + a * uy + b * vy);
            if x >= 0.0 && y >= 0.0 && (x as usize) < width && (y as usize) < height {
                let d = depth_mm.get(y as usize * width + x as usize).copied();
                if let Some(d @ 1..) = d {
                    samples.push((x, y, d));
                }
            }
        }
    }
    samples
}

/// The nearest-tenth quantile of the valid (non-zero) depth samples between the jaws
/// (the middle half of the rectangle along its closing axis), millimetres.
pub fn robust_depth_mm(
    g: &GraspRect,
    depth_mm: &[u16],
    width: usize,
    height: usize,
) -> Option<f32> {
    let mut samples: Vec<u16> = rect_samples(g, depth_mm, width, height)
        .into_iter()
        .map(|s| s.2)
        .collect();
    if samples.is_empty() {
        return None;
    }
    samples.sort_unstable();
    // The object's top surface: a thin rim or handle fills only part of the samples.
    Some(samples[samples.len() / 10] as f32)
}

/// How high the rectangle's contents stand above the table: the 90th percentile of the samples'
/// heights over `table`, each deprojected at its own pixel (under a tilted view the table's depth
/// varies across the rectangle), metres.
pub fn top_height_m(
    g: &GraspRect,
    depth_mm: &[u16],
    width: usize,
    height: usize,
    k: &Intrinsics,
    table: &Plane,
) -> Option<f64> {
    let mut heights: Vec<f64> = rect_samples(g, depth_mm, width, height)
        .into_iter()
        .map(|(x, y, d)| table.height(&deproject(k, x as f64, y as f64, d as f64 / 1000.0)))
        .collect();
    if heights.is_empty() {
        return None;
    }
    heights.sort_unstable_by(f64::total_cmp);
    Some(heights[heights.len() * 9 / 10])
}

fn deproject(k: &Intrinsics, u: f64, v: f64, z: f64) -> Point3<f64> {
    Point3::new(
        (u - k.cx as f64) * z / k.fx as f64,
        (v - k.cy as f64) * z / k.fy as f64,
        z,
    )
}

/// Plans the grasp `g` on a frame with `depth_mm` and intrinsics `k`, approaching against the
/// normal of `table` when there is one (else along the optical axis). Does not check collisions:
/// see [`check_fingers`].
pub fn plan(
    g: &GraspRect,
    depth_mm: &[u16],
    width: usize,
    height: usize,
    k: &Intrinsics,
    cfg: &PlannerConfig,
    table: Option<&Plane>,
) -> Result<PlannedGrasp, PlanError> {
    if !crate::table::intrinsics_ok(k) {
        return Err(PlanError::BadIntrinsics(*k));
    }
    if depth_mm.len() < width * height {
        return Err(PlanError::NoDepth { x: g.x, y: g.y });
    }
    let z = robust_depth_mm(g, depth_mm, width, height)
        .ok_or(PlanError::NoDepth { x: g.x, y: g.y })? as f64
        / 1000.0;
    let (approach, source) = match table {
        Some(p) => (-p.normal.into_inner(), ApproachSource::TableNormal),
        None => (Vector3::z(), ApproachSource::OpticalAxis),
    };
    let centre = deproject(k, g.x as f64, g.y as f64, z);
    let jaws = opening(g, k, cfg, &approach, &centre)?;
    if let (Some(p), true) = (table, cfg.min_object_height_m > 0.0) {
        let top = top_height_m(g, depth_mm, width, height, k, p).unwrap_or(0.0);
        if top < cfg.min_object_height_m {
            return Err(PlanError::OnTable {
                height_mm: top * 1e3,
                min_mm: cfg.min_object_height_m * 1e3,
            });
        }
    }
    pose(cfg, centre, approach, source, table, jaws, z)
}

/// Plans the grasp `g` without depth ([`crate::depth`]): its centre where the ray through the
/// rectangle's centre pixel meets `table` (camera frame) raised by `grasp_height_m`, the rest as
/// [`plan`] does with that table (the approach against its normal, or along the optical axis
/// when `along_normal` is false; the opening on the plane through the centre; the fingertips
/// stopping the table clearance above the table). There is no bare-table check: nothing measures
/// the object. Does not check collisions: see [`check_fingers_on_plane`].
pub fn plan_on_plane(
    g: &GraspRect,
    k: &Intrinsics,
    cfg: &PlannerConfig,
    table: &Plane,
    grasp_height_m: f64,
    along_normal: bool,
) -> Result<PlannedGrasp, PlanError> {
    if !crate::table::intrinsics_ok(k) {
        return Err(PlanError::BadIntrinsics(*k));
    }
    let centre = crate::depth::ray_plane(k, g.x as f64, g.y as f64, table, grasp_height_m).ok_or(
        PlanError::MissesTable {
            x: g.x,
            y: g.y,
            height_mm: grasp_height_m * 1e3,
        },
    )?;
    let (approach, source) = if along_normal {
        (-table.normal.into_inner(), ApproachSource::TableNormal)
    } else {
        (Vector3::z(), ApproachSource::OpticalAxis)
    };
    let jaws = opening(g, k, cfg, &approach, &centre)?;
    pose(cfg, centre, approach, source, Some(table), jaws, centre.z)
}

/// The jaw tips of `g` and the opening between them, metres: the tips lie on the plane through
/// `centre` perpendicular to the approach (parallel to the table); under a tilted view, equal
/// camera depth would skew the closing axis. Refuses an opening over the gripper's limit.
fn opening(
    g: &GraspRect,
    k: &Intrinsics,
    cfg: &PlannerConfig,
    approach: &Vector3<f64>,
    centre: &Point3<f64>,
) -> Result<(Point3<f64>, Point3<f64>, f64), PlanError> {
    let t = (g.theta_deg as f64).to_radians();
    let (du, dv) = (t.cos() * g.w as f64 / 2.0, -t.sin() * g.w as f64 / 2.0);
    let (cu, cv) = (g.x as f64, g.y as f64);
    let on_plane = |u: f64, v: f64| {
        let ray = deproject(k, u, v, 1.0).coords;
        let s = approach.dot(&ray);
        (s > 1e-6).then(|| Point3::from(ray * (approach.dot(&centre.coords) / s)))
    };
    let (Some(tip_a), Some(tip_b)) = (on_plane(cu - du, cv - dv), on_plane(cu + du, cv + dv))
    else {
        return Err(PlanError::NoDepth { x: g.x, y: g.y });
    };
    let width_m = (tip_b - tip_a).norm();
    let max_m = cfg.gripper_max_opening_m;
    if !width_m.is_finite() || width_m > max_m * (1.0 + OPENING_TOLERANCE) {
        return Err(PlanError::TooWide { width_m, max_m });
    }
    // Just over the limit is measurement error on an opening annotated at it (the object plus a
    // reduced margin still fits): open fully.
    Ok((tip_a, tip_b, width_m.min(max_m)))
}

/// The tool pose at `centre` (camera frame) with z along `approach` and x along the closing axis
/// of the jaw tips, in the base frame too, and how far the fingertips may go past it (stopping
/// the table clearance above `table`).
fn pose(
    cfg: &PlannerConfig,
    centre: Point3<f64>,
    approach: Vector3<f64>,
    source: ApproachSource,
    table: Option<&Plane>,
    (tip_a, tip_b, width_m): (Point3<f64>, Point3<f64>, f64),
    depth_m: f64,
) -> Result<PlannedGrasp, PlanError> {
    // Tool frame in the camera frame: z = approach, x = closing axis.
    let closing = (tip_b - tip_a).normalize();
    let x = (closing - approach * closing.dot(&approach)).normalize();
    if !x.iter().all(|c| c.is_finite()) {
        // A zero-width grasp has no closing axis.
        return Err(PlanError::TooWide {
            width_m,
            max_m: cfg.gripper_max_opening_m,
        });
    }
    let y = approach.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, approach]));
    let t_camera_from_tool = Isometry3::from_parts(
        Translation3::from(centre.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    );
    let t_base_from_tool = cfg.t_base_from_camera * t_camera_from_tool;
    let approach_base = cfg.t_base_from_camera.rotation * approach;
    let position = Point3::from(t_base_from_tool.translation.vector);
    let f = &cfg.fingers;
    let tip_m = match table {
        Some(p) => (p.height(&centre) - f.table_clearance_m).clamp(0.0, f.insertion_m),
        None => f.insertion_m,
    };
    Ok(PlannedGrasp {
        t_base_from_tool,
        t_camera_from_tool,
        pre_grasp_base_m: position - approach_base * cfg.pre_grasp_offset_m,
        approach_base,
        approach_source: source,
        width_m,
        depth_m,
        tip_m,
    })
}

/// Rejects a planned grasp whose finger boxes meet at least [`FingerConfig::min_points`] points
/// of the depth cloud.
pub fn check_fingers(
    p: &PlannedGrasp,
    depth_mm: &[u16],
    width: usize,
    height: usize,
    k: &Intrinsics,
    cfg: &FingerConfig,
) -> Result<(), PlanError> {
    let hits = finger_collisions(
        &p.t_camera_from_tool,
        p.width_m,
        p.tip_m,
        depth_mm,
        width,
        height,
        k,
        cfg,
    );
    if hits.iter().any(|&n| n >= cfg.min_points.max(1)) {
        return Err(PlanError::FingerCollision(hits));
    }
    Ok(())
}

/// The finger check without a point cloud ([`crate::depth`]): rejects a planned grasp when a
/// corner of either finger box comes within [`FingerConfig::margin_m`] of `table` (camera frame)
/// or below it. With the approach against the table normal the fingertips stop
/// [`FingerConfig::table_clearance_m`] above the table ([`plan_on_plane`]), so this refuses only
/// grasp points lower than that, or fingers tilted into the table by an optical-axis approach;
/// neighbouring objects are not seen.
pub fn check_fingers_on_plane(
    p: &PlannedGrasp,
    table: &Plane,
    cfg: &FingerConfig,
) -> Result<(), PlanError> {
    let lowest = finger_boxes(&p.t_camera_from_tool, p.width_m, p.tip_m, cfg)
        .iter()
        .flat_map(|b| {
            let h = b.half_extents;
            (0..8).map(move |c| {
                let s = |bit: usize| if c & bit != 0 { 1.0 } else { -1.0 };
                b.t_camera_from_box * Point3::new(s(1) * h.x, s(2) * h.y, s(4) * h.z)
            })
        })
        .map(|c| table.height(&c))
        .fold(f64::INFINITY, f64::min);
    if lowest.is_nan() || lowest < cfg.margin_m {
        return Err(PlanError::TableCollision {
            height_mm: lowest * 1e3,
            margin_mm: cfg.margin_m * 1e3,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::tests::k;

    #[test]
    fn centre_grasp_on_a_flat_plane_lands_below_the_camera() {
        let (w, h) = (640, 480);
        let depth = vec![700u16; w * h];
        let g = GraspRect {
            x: 320.0,
            y: 240.0,
            w: 60.0,
            h: 20.0,
            theta_deg: 0.0,
            score: 1.0,
        };
        let p = plan(&g, &depth, w, h, &k(), &PlannerConfig::default(), None).unwrap();
        // 60 px at 0.7 m with f = 600: 0.07 m.
        assert!((p.width_m - 0.07).abs() < 1e-9, "{}", p.width_m);
        let pos = p.t_base_from_tool.translation.vector;
        // Camera at (0.5, 0, 0.7) looking down: the table point below it is (0.5, 0, 0).
        assert!((pos - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-9, "{pos}");
        // Approach points down in the base frame; the pre-grasp is 10 cm above.
        assert!((p.approach_base - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
        assert!((p.pre_grasp_base_m.z - 0.10).abs() < 1e-9);
        // Closing axis (θ = 0, image x) is the camera x axis = base x.
        let x_tool = p.t_base_from_tool.rotation * Vector3::x();
        assert!((x_tool - Vector3::x()).norm() < 1e-9, "{x_tool}");
    }

    #[test]
    fn rotated_grasp_off_centre_and_failures() {
        let (w, h) = (640, 480);
        let mut depth = vec![800u16; w * h];
        let g = GraspRect {
            x: 420.0,
            y: 240.0,
            w: 30.0,
            h: 10.0,
            theta_deg: 90.0,
            score: 1.0,
        };
        let p = plan(&g, &depth, w, h, &k(), &PlannerConfig::default(), None).unwrap();
        let pos = p.t_base_from_tool.translation.vector;
        // 100 px right of centre at 0.8 m: 0.1333 m along camera x = base x.
        assert!((pos.x - (0.5 + 100.0 * 0.8 / 600.0)).abs() < 1e-9, "{pos}");
        // θ = 90°: closing along image −y = camera −y = base +y (camera y is base −y).
        let x_tool = p.t_base_from_tool.rotation * Vector3::x();
        assert!((x_tool - Vector3::y()).norm() < 1e-9, "{x_tool}");
        let wide = GraspRect { w: 200.0, ..g };
        assert!(matches!(
            plan(&wide, &depth, w, h, &k(), &PlannerConfig::default(), None),
            Err(PlanError::TooWide { .. })
        ));
        depth.iter_mut().for_each(|d| *d = 0);
        assert!(matches!(
            plan(&g, &depth, w, h, &k(), &PlannerConfig::default(), None),
            Err(PlanError::NoDepth { .. })
        ));
    }
}
