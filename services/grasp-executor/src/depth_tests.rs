//! Planning without depth (`--depth plane`, [`crate::depth`]) against planning with it, on the
//! synthetic world.

use super::*;
use crate::tests::{decide_one, planner_with};
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use sketchgrasp_ipc_types::MAX_DETECTIONS;
use sketchgrasp_ipc_types::{depth_source, outcome_status, Category, FrameMeta, GraspRect};
use sketchgrasp_world::{Scene, SceneConfig};

fn detections(grasps: &[GraspRect]) -> GraspDetections {
    let mut d = GraspDetections::default();
    for (i, g) in grasps.iter().take(MAX_DETECTIONS).enumerate() {
        d.grasps[i] = *g;
    }
    d.count = grasps.len().min(MAX_DETECTIONS) as u32;
    d
}

/// The hand-eye extrinsic of a synthetic scene: the base frame is the world's table frame (z up,
/// origin on the table below the camera) moved 0.5 m along −x, like the default extrinsic's; the
/// table is at base z = 0.
fn world_extrinsic(scene: &Scene) -> Isometry3<f64> {
    let r = scene.camera.r_table_from_camera();
    let m = Matrix3::from_fn(|i, j| r[i][j] as f64);
    Isometry3::from_parts(
        Translation3::new(0.5, 0.0, scene.camera.height_mm as f64 / 1000.0),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)),
    )
}

fn meta(scene: &Scene, seed: u64, has_depth: u32) -> FrameMeta {
    let size = (scene.width, scene.height);
    FrameMeta {
        has_depth,
        ..FrameMeta::synthetic(size, scene.intrinsics.pinhole(), seed, size)
    }
}

/// One ground-truth grasp planned both ways: base-frame positions (depth, plane, world truth).
struct Pair {
    category: &'static str,
    depth: Vector3<f64>,
    plane: Vector3<f64>,
    truth: Vector3<f64>,
    /// The opening with depth, without.
    widths_m: [f64; 2],
}

impl Pair {
    /// The cup's grasps across its body: their centre pixel shows the cup's floor (6 mm up).
    fn across_a_cup(&self) -> bool {
        self.category == "cup" && self.truth.z < 0.02
    }
}

/// The issue's bar: "a synthetic frame without its depth gives grasp poses within 1 cm of those
/// with depth on a flat table".
///
/// Every ground-truth grasp of 30 synthetic scenes at the demo's 320 × 240 (random camera height
/// 0.6–0.8 m and tilt 0–15°; the world's table is flat, and the executor is given each scene's
/// camera pose as its extrinsic) is planned by the executor's `plan_decision` twice under the
/// default `--depth auto`: on the frame with its depth, and on the same frame with its depth
/// zeroed and `has_depth = 0` (the table plane, the grasp point at the category's typical
/// height). Where both are executed, what is compared:
///
/// - the position on the table plane (base x, y): within 1 cm for every grasp except the cup's
///   grasps across its body: there the rectangle's centre pixel shows the cup's floor, 6 mm up,
///   which no one height for "cup" can serve together with the rim at 90–100 mm (those grasps
///   are printed, not asserted);
/// - the height (base z): depth measures the object's top between the jaws, the plane takes the
///   category's typical height, so they differ by how far this object's top is from its
///   category's; asserted within the world's spread of that height per category ([`spread_mm`],
///   from `world/src/shapes/`: cup 19 mm, apple 15, screwdriver 13, toothpaste 11, mouse 9,
///   banana 5, knife 3, toothbrush 0.5) plus the depth path's noise ([`DEPTH_NOISE_MM`], 4.4);
/// - the approach (both against the table normal, within 1°) and the opening (within 3 mm; the
///   cup's body grasps excluded as above);
/// - and both against the world's ground-truth grasp centre, printed.
///
/// Measured when written (559 of 601 grasps planned both ways; the other 42 the depth path
/// refuses, mostly fingers meeting a neighbour, which the plane cannot see): x/y apart at most
/// 8.8 mm (a cup's handle, 15 mm below the cup's 91), screwdriver 5.4, toothpaste 5.0, the
/// others under 4; across a cup's body up to 20.6 mm.
#[test]
fn a_synthetic_frame_without_depth_plans_within_1_cm_of_its_depth() {
    let mut pairs = Vec::new();
    let (mut tried, mut depth_only, mut plane_only) = (0, 0, 0);
    for seed in 0..30u64 {
        let scene = Scene::generate(&SceneConfig::with_size(320, 240), seed).unwrap();
        let mut cfg = ExecutorConfig::default();
        cfg.planner.t_base_from_camera = world_extrinsic(&scene);
        let with = DepthFrame {
            meta: meta(&scene, seed, 1),
            depth_mm: &scene.depth_mm,
        };
        let zeros = vec![0u16; scene.depth_mm.len()];
        let without = DepthFrame {
            meta: meta(&scene, seed, 0),
            depth_mm: &zeros,
        };
        for inst in &scene.instances {
            let category = Category::new(inst.category.name()).unwrap();
            for (g, tg) in inst.grasps.iter().zip(&inst.table_grasps) {
                tried += 1;
                let det = detections(&[GraspRect::from(*g)]);
                let (a, _) = plan_decision(&det, Some(&with), &category, &cfg);
                let (b, _) = plan_decision(&det, Some(&without), &category, &cfg);
                assert_eq!(a.outcome.depth_source, depth_source::FRAME);
                assert_eq!(b.outcome.depth_source, depth_source::PLANE);
                assert!(b.table.is_none(), "no fit without depth");
                let (ca, cb) = match (a.command, b.command) {
                    (Some(ca), Some(cb)) => (ca, cb),
                    (Some(_), None) => {
                        depth_only += 1;
                        eprintln!(
                            "seed {seed} {}: only with depth: {:?}",
                            inst.category.name(),
                            b.rejected
                        );
                        continue;
                    }
                    (None, Some(_)) => {
                        plane_only += 1;
                        continue;
                    }
                    (None, None) => continue,
                };
                let approach = Vector3::from(ca.approach_base);
                let angle = approach
                    .angle(&Vector3::from(cb.approach_base))
                    .to_degrees();
                assert!(angle < 1.0, "seed {seed}: approaches {angle:.2}° apart");
                let c = tg.centre_mm;
                pairs.push(Pair {
                    category: inst.category.name(),
                    depth: Vector3::from(ca.position_base_m),
                    plane: Vector3::from(cb.position_base_m),
                    truth: Vector3::new(
                        0.5 + c[0] as f64 / 1000.0,
                        c[1] as f64 / 1000.0,
                        c[2] as f64 / 1000.0,
                    ),
                    widths_m: [ca.width_m, cb.width_m],
                });
            }
        }
    }
    let xy = |v: Vector3<f64>| v.xy().norm() * 1e3;
    let categories: std::collections::BTreeSet<&str> = pairs.iter().map(|p| p.category).collect();
    eprintln!(
        "{tried} grasps, {} planned both ways, {depth_only} only with depth, {plane_only} only without",
        pairs.len()
    );
    eprintln!(
        "{:12} {:>4}  plane−depth: xy p50 / max, |z| max (mm); vs truth xy max: depth / plane",
        "category", "n"
    );
    let mut groups: Vec<(String, Vec<&Pair>)> = categories
        .iter()
        .map(|c| {
            let of = pairs
                .iter()
                .filter(|p| p.category == *c && !p.across_a_cup());
            (c.to_string(), of.collect())
        })
        .collect();
    let body: Vec<&Pair> = pairs.iter().filter(|p| p.across_a_cup()).collect();
    groups.push(("cup (body)".into(), body));
    for (c, of) in &groups {
        if of.is_empty() {
            continue;
        }
        let mut d: Vec<f64> = of.iter().map(|p| xy(p.plane - p.depth)).collect();
        d.sort_by(f64::total_cmp);
        let dz = of
            .iter()
            .map(|p| (p.plane.z - p.depth.z).abs() * 1e3)
            .fold(0.0, f64::max);
        let max = |f: &dyn Fn(&Pair) -> f64| of.iter().map(|p| f(p)).fold(0.0, f64::max);
        eprintln!(
            "{c:12} {:4}  {:5.1} / {:5.1}  {:5.1};  {:5.1} / {:5.1}; opening max {:4.1}",
            of.len(),
            d[d.len() / 2],
            d[d.len() - 1],
            dz,
            max(&|p| xy(p.depth - p.truth)),
            max(&|p| xy(p.plane - p.truth)),
            max(&|p| (p.widths_m[0] - p.widths_m[1]).abs() * 1e3),
        );
    }
    assert!(pairs.len() * 10 >= tried * 8, "{} of {tried}", pairs.len());
    assert_eq!(categories.len(), 8, "{categories:?}");
    let mut failed = Vec::new();
    for p in pairs.iter().filter(|p| !p.across_a_cup()) {
        let (dxy, dz) = (xy(p.plane - p.depth), (p.plane.z - p.depth.z).abs() * 1e3);
        let dw = (p.widths_m[0] - p.widths_m[1]).abs() * 1e3;
        if dxy >= 10.0 {
            failed.push(format!("{} xy {dxy:.1} mm", p.category));
        }
        if dz > spread_mm(p.category) + DEPTH_NOISE_MM {
            failed.push(format!("{} z {dz:.1} mm", p.category));
        }
        if dw >= 3.0 {
            failed.push(format!("{} opening {dw:.1} mm", p.category));
        }
    }
    assert!(failed.is_empty(), "{} off: {failed:?}", failed.len());
}

/// How far one object's top at a grasp can stand from its category's typical height
/// ([`typical_grasp_height_m`]) in the world's models, mm: from the size ranges of
/// `world/src/shapes/random.rs` at the grasp axes of `grasps.rs` (heights in `footprint.rs`).
fn spread_mm(category: &str) -> f64 {
    match category {
        // 2·r·squash over r 35–41, squash 0.85–0.95: 59.5–77.9; the stem +6, its dimple −4.
        "apple" => 15.0,
        // 0.85·2·r0·√(1 − |t|³), r0 16–19, t up to 0.6: 24.1–32.3.
        "banana" => 5.0,
        // The rim 90–100, the handle at 0.8 of it: 72–80 (not the floor across the body).
        "cup" => 19.0,
        // The handle's height, 12–18.
        "knife" => 3.0,
        // h 32–38 times 0.745–0.997 along the body, ±1 mm of wheel and seam: 24.8–37.9.
        "mouse" => 9.0,
        // The handle 2·r, 28–32; the shaft at the handle's axis plus its radius, 16.5–19.5.
        "screwdriver" => 13.0,
        // The handle's ridge, 4 + 7 (f32 rounding).
        "toothbrush" => 0.5,
        // The tube from 13.9 (near the crimp) to 30.2, the cap 24–30.
        "toothpaste" => 11.0,
        _ => unreachable!("{category}"),
    }
}

/// The depth path's own scatter in the height of a grasp point, mm: twice the world's depth
/// noise σ = 0.6 + 2.5·10⁻⁶·z² mm at its farthest camera (0.8 m: σ = 2.2 mm), which the nearest
/// tenth of the samples between the jaws (the robust depth) shifts towards the camera.
const DEPTH_NOISE_MM: f64 = 4.4;

/// The per-category heights against the world: the median height of the ground-truth grasps'
/// centres on the object's top (`TableGrasp::centre_mm`, 200 scenes) within 1 mm of
/// [`typical_grasp_height_m`], every grasp within its category's spread ([`spread_mm`]; the
/// cup's floor, across its body, aside).
#[test]
fn category_heights_match_the_worlds_ground_truth_grasps() {
    let mut heights: std::collections::BTreeMap<&str, Vec<f64>> = Default::default();
    for seed in 200..400u64 {
        let scene = Scene::generate(&SceneConfig::with_size(320, 240), seed).unwrap();
        for inst in &scene.instances {
            let h = heights.entry(inst.category.name()).or_default();
            h.extend(inst.table_grasps.iter().map(|t| t.centre_mm[2] as f64));
        }
    }
    assert_eq!(heights.len(), 8);
    for h in heights.values_mut() {
        h.sort_by(f64::total_cmp);
    }
    for (c, h) in &heights {
        let q = |f: f64| h[((h.len() - 1) as f64 * f) as usize];
        eprintln!(
            "{c:12} {:4} grasps: 0, 10..90, 100 % {:?}",
            h.len(),
            (0..=10)
                .map(|i| q(i as f64 / 10.0).round())
                .collect::<Vec<_>>()
        );
    }
    for (c, h) in &mut heights {
        h.sort_by(f64::total_cmp);
        let (lo, med, hi) = (h[0], h[h.len() / 2], h[h.len() - 1]);
        let table = typical_grasp_height_m(c) * 1e3;
        eprintln!(
            "{c:12} {:4} grasps: {lo:5.1} / {med:5.1} / {hi:5.1} mm (table {table:.0})",
            h.len()
        );
        let q = |f: f64| h[((h.len() - 1) as f64 * f) as usize];
        eprintln!(
            "{c:12} deciles {:?}",
            (1..10)
                .map(|i| q(i as f64 / 10.0).round())
                .collect::<Vec<_>>()
        );
        assert!((med - table).abs() <= 1.0, "{c}: median {med:.1} mm");
        // The cup's body grasps stand on its floor (6 mm): not the rim's height.
        let lo = if *c == "cup" {
            h.iter().copied().find(|&x| x > 20.0).unwrap()
        } else {
            lo
        };
        assert!(
            table - lo <= spread_mm(c) && hi - table <= spread_mm(c),
            "{c}: {lo:.1}..{hi:.1} mm around {table:.0}"
        );
    }
}

/// A table at 0.7 m straight below the default camera (the default extrinsic: the table at base
/// z = 0), 640 × 480, without depth.
fn flat_meta(has_depth: u32) -> FrameMeta {
    FrameMeta {
        width: 640,
        height: 480,
        intrinsics: crate::tests::k(),
        has_depth,
        ..FrameMeta::default()
    }
}

/// The 54 px grasp across the image centre, planned on `table` with its point `h` up.
fn plan_across(cfg: &PlannerConfig, table: &Plane, h: f64, along_normal: bool) -> PlannedGrasp {
    plan_on_plane(
        &across(320.0, 54.0),
        &crate::tests::k(),
        cfg,
        table,
        h,
        along_normal,
    )
    .unwrap()
}

fn across(x: f32, w_px: f32) -> GraspRect {
    GraspRect {
        x,
        y: 240.0,
        w: w_px,
        h: 18.0,
        theta_deg: 0.0,
        score: 1.0,
    }
}

#[test]
fn without_depth_the_grasp_stands_on_the_configured_table() {
    let zeros = vec![0u16; 640 * 480];
    let frame = DepthFrame::new(flat_meta(0), &zeros);
    let cfg = ExecutorConfig::default();
    let mut robot = SimulatedRobot::default();
    let cup = Category::new("cup").unwrap();
    // 60 px at the cup's 0.7 − 0.091 = 0.609 m: 6.09 cm, 100 px right of the centre.
    let d = decide_one(&[across(420.0, 60.0)], &frame, &cup, &cfg);
    assert_eq!(d.outcome.depth_source, depth_source::PLANE);
    assert_eq!(d.outcome.status, outcome_status::UNJUDGED);
    assert_eq!(d.approach, Some(ApproachSource::TableNormal));
    let cmd = d.command.expect("planned on the plane");
    let pos = Vector3::from(cmd.position_base_m);
    let want = Vector3::new(0.5 + 100.0 * 0.609 / 600.0, 0.0, 0.091);
    assert!((pos - want).norm() < 1e-9, "{pos} vs {want}");
    assert!((cmd.width_m - 60.0 * 0.609 / 600.0).abs() < 1e-9);
    assert!((Vector3::from(cmd.approach_base) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
    // An unknown category: the fallback height.
    let d = decide(
        &detections(&[across(320.0, 54.0)]),
        Some(&frame),
        &Category::default(),
        &cfg,
        &mut robot,
    );
    let z = d.command.unwrap().position_base_m[2];
    assert!((z - FALLBACK_GRASP_HEIGHT_M).abs() < 1e-9, "{z}");
    // A raised table (--table-height 0.2): everything 0.2 m up, the camera still above it.
    let raised = planner_with(|p| p.table_height_m = 0.2);
    let d = decide_one(&[across(320.0, 54.0)], &frame, &cup, &raised);
    let p = Vector3::from(d.command.unwrap().position_base_m);
    assert!((p - Vector3::new(0.5, 0.0, 0.291)).norm() < 1e-9, "{p}");

    // --depth frame keeps today's behaviour: no depth, every grasp rejected.
    let frame_only = ExecutorConfig {
        depth: DepthMode::Frame,
        ..ExecutorConfig::default()
    };
    let d = decide_one(&[across(320.0, 54.0)], &frame, &cup, &frame_only);
    assert_eq!(d.outcome.depth_source, depth_source::FRAME);
    assert_eq!(d.outcome.status, outcome_status::REJECTED);
    assert!(
        matches!(d.rejected[..], [(0, PlanError::NoDepth { .. })]),
        "{:?}",
        d.rejected
    );
    // The camera below the table: no plane to plan on.
    let below = planner_with(|p| p.table_height_m = 0.8);
    let d = decide_one(&[across(320.0, 54.0)], &frame, &cup, &below);
    assert!(
        matches!(d.rejected[..], [(0, PlanError::NoTablePlane)]),
        "{:?}",
        d.rejected
    );
    // Too wide at that height is still too wide; no grasps is still no grasp (from the plane).
    let d = decide_one(&[across(320.0, 120.0)], &frame, &cup, &cfg);
    assert!(
        matches!(d.rejected[..], [(0, PlanError::TooWide { .. })]),
        "{:?}",
        d.rejected
    );
    let d = decide(
        &GraspDetections::default(),
        Some(&frame),
        &cup,
        &cfg,
        &mut robot,
    );
    assert_eq!(d.outcome.status, outcome_status::NO_GRASP);
    assert_eq!(d.outcome.depth_source, depth_source::PLANE);
}

#[test]
fn without_depth_the_fingers_are_checked_against_the_table_plane() {
    let cfg = PlannerConfig::default();
    let table = table_plane_in_camera(&cfg.t_base_from_camera, 0.0).unwrap();
    let f = &cfg.fingers;
    // Against the normal the fingertips stop the clearance above the table: a 3 cm grasp point
    // lets them reach 1.5 cm past it, a 1.1 cm one only 3 mm, and both pass.
    for (h, tip) in [(0.03, f.insertion_m), (0.011, 0.011 - f.table_clearance_m)] {
        let p = plan_across(&cfg, &table, h, true);
        assert!((p.tip_m - tip).abs() < 1e-12, "{h}: {}", p.tip_m);
        assert_eq!(check_fingers_on_plane(&p, &table, f), Ok(()));
    }
    // A grasp point 2 mm up: the fingertips cannot stay clear of the table.
    let low = plan_across(&cfg, &table, 0.002, true);
    assert_eq!(low.tip_m, 0.0);
    match check_fingers_on_plane(&low, &table, f) {
        Err(PlanError::TableCollision { height_mm, .. }) => {
            assert!((height_mm - 2.0).abs() < 1e-9, "{height_mm}")
        }
        r => panic!("{r:?}"),
    }
    // Along the optical axis of a camera tilted 40°, the fingers are tilted into the table: the
    // fingertips reach 11 − 8 = 3 mm past the grasp point along the axis (2.3 mm down), and the
    // box's 20 mm along the jaw, 40° off the table, dips a corner 6.4 mm lower: 2.3 mm up, inside
    // the 3 mm margin. The lowest corner by hand, in the base frame, against the check's.
    let tilted = PlannerConfig {
        t_base_from_camera: Isometry3::from_parts(
            Translation3::new(0.5, 0.0, 0.7),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), (180f64 + 40.0).to_radians()),
        ),
        ..PlannerConfig::default()
    };
    let table = table_plane_in_camera(&tilted.t_base_from_camera, 0.0).unwrap();
    let p = plan_across(&tilted, &table, 0.011, false);
    assert_eq!(p.approach_source, ApproachSource::OpticalAxis);
    assert!((p.tip_m - 0.003).abs() < 1e-12, "{}", p.tip_m);
    let boxes = collision::finger_boxes(&p.t_camera_from_tool, p.width_m, p.tip_m, f);
    let mut lowest = f64::INFINITY;
    for b in &boxes {
        for c in 0..8 {
            let s = |bit: usize| if c & bit != 0 { 1.0 } else { -1.0 };
            let h = b.half_extents;
            let q = b.t_camera_from_box * Point3::new(s(1) * h.x, s(2) * h.y, s(4) * h.z);
            lowest = lowest.min((tilted.t_base_from_camera * q).z);
        }
    }
    assert!((lowest - 0.0023).abs() < 2e-4, "{lowest}");
    // Against the normal, the same grasp passes.
    let p = plan_across(&tilted, &table, 0.011, true);
    assert_eq!(check_fingers_on_plane(&p, &table, f), Ok(()));
    let p = plan_across(&tilted, &table, 0.011, false);
    assert!(matches!(
        check_fingers_on_plane(&p, &table, f),
        Err(PlanError::TableCollision { height_mm, .. }) if (height_mm - lowest * 1e3).abs() < 1e-6
    ));
}

/// `--depth auto` on frames with depth is `--depth frame`: the same decision, field for field.
#[test]
fn frames_with_depth_decide_as_before() {
    let mut robot = SimulatedRobot::default();
    for seed in 0..4u64 {
        let scene = Scene::generate(&SceneConfig::with_size(320, 240), seed).unwrap();
        let frame = DepthFrame {
            meta: meta(&scene, seed, 1),
            depth_mm: &scene.depth_mm,
        };
        let grasps: Vec<GraspRect> = scene
            .instances
            .iter()
            .flat_map(|i| i.grasps.iter().map(|g| GraspRect::from(*g)))
            .collect();
        let cat = Category::new(scene.instances[0].category.name()).unwrap();
        for chunk in grasps.chunks(3) {
            let det = detections(chunk);
            let [a, b] = [DepthMode::Auto, DepthMode::Frame].map(|depth| {
                let cfg = ExecutorConfig {
                    depth,
                    ..ExecutorConfig::default()
                };
                decide(&det, Some(&frame), &cat, &cfg, &mut robot)
            });
            assert_eq!(a.outcome, b.outcome);
            assert_eq!(a.command, b.command);
            assert_eq!(
                (a.table, a.approach, a.executed),
                (b.table, b.approach, b.executed)
            );
            assert_eq!(a.rejected, b.rejected);
            assert_eq!(a.outcome.depth_source, depth_source::FRAME);
        }
    }
}
