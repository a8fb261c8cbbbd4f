use super::*;
use nalgebra::Vector3;
use sketchgrasp_ipc_types::{outcome_status, Category, FrameMeta, GraspRect, Stage};
use sketchgrasp_ipc_types::{Intrinsics, MAX_DETECTIONS};
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_world::{Scene, SceneConfig};

/// The planner tests' camera: 600 px focal length, centred on a 640×480 image.
/// `decide` on `grasps` with a fresh simulated robot (it only caches the scene it judges by).
pub(crate) fn decide_one(
    grasps: &[GraspRect],
    frame: &DepthFrame,
    category: &Category,
    cfg: &ExecutorConfig,
) -> Decision {
    let mut robot = SimulatedRobot::default();
    decide(&detections(grasps), Some(frame), category, cfg, &mut robot)
}

/// The default executor with its planner changed by `f`.
pub(crate) fn planner_with(f: impl FnOnce(&mut PlannerConfig)) -> ExecutorConfig {
    let mut cfg = ExecutorConfig::default();
    f(&mut cfg.planner);
    cfg
}

pub(crate) fn k() -> Intrinsics {
    Intrinsics {
        fx: 600.0,
        fy: 600.0,
        cx: 320.0,
        cy: 240.0,
    }
}

fn rect(g: &Grasp) -> GraspRect {
    GraspRect::from(*g)
}

fn detections(grasps: &[GraspRect]) -> GraspDetections {
    let mut d = GraspDetections::default();
    for (i, g) in grasps.iter().take(MAX_DETECTIONS).enumerate() {
        d.grasps[i] = *g;
    }
    d.count = grasps.len().min(MAX_DETECTIONS) as u32;
    d
}

fn synthetic(seed: u64) -> (Scene, FrameMeta) {
    let cfg = SceneConfig::with_size(640, 480);
    let s = Scene::generate(&cfg, seed).unwrap();
    let meta = FrameMeta::synthetic(
        (s.width, s.height),
        s.intrinsics.pinhole(),
        seed,
        (cfg.width, cfg.height),
    );
    (s, meta)
}

#[test]
fn synthetic_frames_give_valid_commands_against_the_table_normal() {
    let cfg = ExecutorConfig::default();
    let mut robot = SimulatedRobot::default();
    let (mut executed, mut hits, mut tried) = (0, 0, 0);
    for seed in 0..6u64 {
        let (scene, meta) = synthetic(seed);
        let frame = DepthFrame::new(meta, &scene.depth_mm);
        // The table normal from the plane fit against the world's camera tilt.
        let fit = fit_table(&scene.depth_mm, 640, 480, &meta.intrinsics, &cfg.plane).unwrap();
        let (s, c) = scene.camera.tilt_deg.to_radians().sin_cos();
        let truth = Vector3::new(0.0, s as f64, c as f64);
        let err = (-fit.plane.normal.into_inner()).angle(&truth).to_degrees();
        assert!(err < 1.0, "seed {seed}: normal off by {err}°");
        let height = scene.camera.height_mm as f64 / 1000.0;
        assert!(
            (fit.plane.d - height).abs() < 0.005,
            "seed {seed}: {}",
            fit.plane.d
        );

        // Each ground-truth grasp of the first object, as the top detection.
        let inst = &scene.instances[0];
        let category = Category::new(inst.category.name()).unwrap();
        for g in &inst.grasps {
            tried += 1;
            let d = decide(
                &detections(&[rect(g)]),
                Some(&frame),
                &category,
                &cfg,
                &mut robot,
            );
            assert_eq!(d.outcome.has_grasp, 1);
            let Some(cmd) = d.command else {
                assert_eq!(d.outcome.status, outcome_status::REJECTED);
                assert_eq!(d.rejected.len(), 1);
                // A real grasp stands on an object, never on the bare table.
                assert!(
                    !matches!(d.rejected[0].1, PlanError::OnTable { .. }),
                    "seed {seed}: {} grasp {g:?}: {}",
                    inst.category.name(),
                    d.rejected[0].1
                );
                continue;
            };
            executed += 1;
            assert_eq!(cmd.valid, 1);
            assert_eq!(d.approach, Some(ApproachSource::TableNormal));
            let q = UnitQuaternion::from_quaternion(Quaternion::new(
                cmd.orientation_base_xyzw[3],
                cmd.orientation_base_xyzw[0],
                cmd.orientation_base_xyzw[1],
                cmd.orientation_base_xyzw[2],
            ));
            let approach = Vector3::from(cmd.approach_base);
            // Tool z is the approach; the approach is the table normal moved to the base.
            assert!((q * Vector3::z() - approach).norm() < 1e-9);
            let want = cfg.planner.t_base_from_camera.rotation * truth;
            assert!(approach.angle(&want).to_degrees() < 1.0);
            let pre = Vector3::from(cmd.pre_grasp_base_m);
            let pos = Vector3::from(cmd.position_base_m);
            assert!((pos - pre - approach * 0.10).norm() < 1e-9);
            // The world's opening fits the gripper and matches the command within 5%.
            let tg = inst.table_grasps[inst.grasps.iter().position(|x| x == g).unwrap()];
            let rel = (cmd.width_m * 1000.0 - tg.opening_mm as f64).abs() / tg.opening_mm as f64;
            assert!(rel < 0.05, "width {} vs {}", cmd.width_m, tg.opening_mm);
            if d.outcome.status == outcome_status::HIT {
                hits += 1;
            }
        }
    }
    eprintln!("ground-truth grasps: {executed} of {tried} pass the collision check, {hits} hits");
    // Ground-truth grasps mostly pass the collision check, and the judge accepts them.
    assert!(executed * 10 >= tried * 6, "{executed} of {tried} executed");
    assert!(hits * 10 >= executed * 9, "{hits} hits of {executed}");
}

/// A synthetic scene at the demo's 320×240, its intrinsics and its table fit.
fn small_scene(seed: u64, cfg: &ExecutorConfig) -> (Scene, Intrinsics, PlaneFit) {
    let scene = Scene::generate(&SceneConfig::with_size(320, 240), seed).unwrap();
    let k = scene.intrinsics;
    let k = Intrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    };
    let fit = fit_table(&scene.depth_mm, 320, 240, &k, &cfg.plane).unwrap();
    (scene, k, fit)
}

/// The world's ground-truth grasps are what the simulated robot counts as hits: nearly all of
/// them must pass the executor's own checks (depth, opening, table, fingers), or the executor
/// would refuse the grasps it is judged on.
#[test]
fn ground_truth_grasps_pass_the_executors_checks_in_every_category() {
    let cfg = ExecutorConfig::default();
    let mut tally: std::collections::BTreeMap<&str, (usize, Vec<String>)> = Default::default();
    for seed in 100..140u64 {
        let (scene, k, fit) = small_scene(seed, &cfg);
        for inst in &scene.instances {
            for g in &inst.grasps {
                let r = rect(g);
                let checked = plan(
                    &r,
                    &scene.depth_mm,
                    320,
                    240,
                    &k,
                    &cfg.planner,
                    Some(&fit.plane),
                )
                .and_then(|p| {
                    check_fingers(&p, &scene.depth_mm, 320, 240, &k, &cfg.planner.fingers)
                });
                let t = tally.entry(inst.category.name()).or_default();
                t.0 += 1;
                if let Err(e) = checked {
                    t.1.push(e.to_string());
                }
            }
        }
    }
    let (mut all, mut refused) = (0, 0);
    for (category, (n, errors)) in &tally {
        eprintln!("{category:12} {n:4} grasps, {:3} refused", errors.len());
        all += n;
        refused += errors.len();
        // Cup handles next to the body do meet a 20 mm finger; everything else passes.
        assert!(
            errors.len() * 5 <= *n,
            "{category}: {} of {n} refused, e.g. {:?}",
            errors.len(),
            errors.first()
        );
    }
    assert!(refused * 100 <= all * 6, "{refused} of {all} refused");
}

#[test]
fn the_table_check_passes_every_real_grasp_and_stops_bare_table_ones() {
    let cfg = ExecutorConfig::default();
    let min = cfg.planner.min_object_height_m;
    let (mut real, mut bare) = (0, 0);
    let (mut lowest_real, mut highest_bare) = (f64::INFINITY, f64::NEG_INFINITY);
    for seed in 100..120u64 {
        let (scene, k, fit) = small_scene(seed, &cfg);
        for inst in &scene.instances {
            for g in &inst.grasps {
                let top = plan::top_height_m(&rect(g), &scene.depth_mm, 320, 240, &k, &fit.plane);
                let top = top.expect("depth under a ground-truth grasp");
                assert!(
                    top >= min,
                    "seed {seed}: {} grasp {g:?} stands {:.1} mm",
                    inst.category.name(),
                    top * 1e3
                );
                real += 1;
                lowest_real = lowest_real.min(top);
            }
        }
        // Rectangles with no object pixel under them (and a margin around).
        let (w, h) = (320i64, 240i64);
        let clear = |cx: i64, cy: i64| {
            (-20..=20).all(|dy: i64| {
                (-20..=20).all(|dx: i64| {
                    let (x, y) = (cx + dx, cy + dy);
                    x < 0
                        || y < 0
                        || x >= w
                        || y >= h
                        || scene.instance_mask[(y * w + x) as usize] == 0
                })
            })
        };
        for cy in (20..h - 20).step_by(25) {
            for cx in (20..w - 20).step_by(25) {
                if !clear(cx, cy) {
                    continue;
                }
                let g = GraspRect {
                    x: cx as f32,
                    y: cy as f32,
                    w: 30.0,
                    h: 10.0,
                    theta_deg: (cx * 7 % 180) as f32,
                    score: 1.0,
                };
                let top = plan::top_height_m(&g, &scene.depth_mm, 320, 240, &k, &fit.plane);
                if let Some(top) = top {
                    assert!(
                        top < min,
                        "seed {seed}: bare table at ({cx}, {cy}) stands {:.1} mm",
                        top * 1e3
                    );
                    bare += 1;
                    highest_bare = highest_bare.max(top);
                }
            }
        }
    }
    eprintln!(
        "{real} real grasps, lowest {:.1} mm; {bare} bare-table rectangles, highest {:.1} mm",
        lowest_real * 1e3,
        highest_bare * 1e3
    );
    assert!(
        real > 200 && bare > 100,
        "{real} real grasps, {bare} bare-table rectangles"
    );
}

/// A table at 0.7 m with a 4 × 2 cm block 3 cm tall at the image centre.
fn block_frame() -> (Vec<u16>, FrameMeta) {
    let k = Intrinsics {
        fx: 600.0,
        fy: 600.0,
        cx: 320.0,
        cy: 240.0,
    };
    let (w, h) = (640usize, 480usize);
    let mut d = vec![700u16; w * h];
    for j in 0..h {
        for i in 0..w {
            let p = table::deproject_pixel(&k, i, j, 0.67);
            if p.x.abs() < 0.02 && p.y.abs() < 0.01 {
                d[j * w + i] = 670;
            }
        }
    }
    let meta = FrameMeta {
        width: w as u32,
        height: h as u32,
        intrinsics: k,
        has_depth: 1,
        ..FrameMeta::default()
    };
    (d, meta)
}

fn across(w_px: f32) -> GraspRect {
    GraspRect {
        x: 320.0,
        y: 240.0,
        w: w_px,
        h: 18.0,
        theta_deg: 0.0,
        score: 1.0,
    }
}

/// A robot that notes when it ran.
struct ClockedRobot {
    ran_at_ns: Option<u64>,
}

impl RobotDriver for ClockedRobot {
    fn execute(
        &mut self,
        _: &GraspRect,
        _: &PlannedGrasp,
        _: &FrameContext<'_>,
    ) -> (u32, Category) {
        std::thread::sleep(std::time::Duration::from_millis(5));
        self.ran_at_ns = Some(sketchgrasp_service_runtime::now_ns());
        (outcome_status::HIT, Category::new("banana").unwrap())
    }
}

#[test]
fn the_command_goes_out_stamped_before_the_robot_runs() {
    let (depth, meta) = block_frame();
    let frame = DepthFrame::new(meta, &depth);
    let mut robot = ClockedRobot { ran_at_ns: None };
    let mut sent = Vec::new();
    let t = sketchgrasp_service_runtime::now_ns();
    let r = respond(
        &Header::default(),
        t,
        &detections(&[across(54.0)]),
        Some(&frame),
        &ExecutorConfig::default(),
        &mut robot,
        &mut |h, c| {
            sent.push((*h, *c));
            Ok(())
        },
    )
    .unwrap();
    let ran_at = robot.ran_at_ns.expect("the robot executed the grasp");
    assert_eq!(r.decision.outcome.status, outcome_status::HIT);
    // One command, sent before the robot ran, with the outcome's header.
    assert_eq!(sent.len(), 1);
    assert_eq!(Some(sent[0].1), r.decision.command);
    assert_eq!(sent[0].0, r.header);
    let stamp = r.header.stamp(Stage::GraspExecutor);
    assert_eq!(stamp.received_ns, t);
    assert!(t <= stamp.computed_ns && stamp.computed_ns <= stamp.published_ns);
    assert!(
        stamp.published_ns < ran_at,
        "the stage stamps include the robot's time"
    );

    // No grasp: no command, the robot never runs, the outcome is still stamped.
    let mut robot = ClockedRobot { ran_at_ns: None };
    let r = respond(
        &Header::default(),
        t,
        &GraspDetections::default(),
        Some(&frame),
        &ExecutorConfig::default(),
        &mut robot,
        &mut |_, _| panic!("no command expected"),
    )
    .unwrap();
    assert!(robot.ran_at_ns.is_none());
    assert_eq!(r.decision.outcome.status, outcome_status::NO_GRASP);
    assert!(r.header.stamp(Stage::GraspExecutor).published_ns >= t);
}

#[test]
fn a_colliding_top_grasp_falls_through_to_the_next() {
    let (depth, meta) = block_frame();
    let frame = DepthFrame::new(meta, &depth);
    let cfg = ExecutorConfig::default();
    let mut robot = SimulatedRobot::default();
    let cat = Category::new("banana").unwrap();
    // 30 px at 0.67 m ≈ 3.4 cm: narrower than the 4 cm block; 54 px ≈ 6 cm clears it.
    let d = decide_one(&[across(30.0), across(54.0)], &frame, &cat, &cfg);
    assert_eq!(d.executed, Some(1));
    assert!(
        matches!(d.rejected[..], [(0, PlanError::FingerCollision(_))]),
        "{:?}",
        d.rejected
    );
    assert_eq!(d.outcome.grasp, across(54.0));
    assert_eq!(d.outcome.status, outcome_status::UNJUDGED);
    let cmd = d.command.unwrap();
    assert!((cmd.width_m - 54.0 * 0.67 / 600.0).abs() < 1e-9);
    // Flat table: the table normal is the optical axis, base −z.
    assert!((Vector3::from(cmd.approach_base) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-3);

    // All colliding (or too wide): REJECTED with the top grasp and a reason per attempt.
    let bad = [across(30.0), across(20.0), across(200.0)];
    let d = decide(&detections(&bad), Some(&frame), &cat, &cfg, &mut robot);
    assert!(d.command.is_none());
    assert_eq!(d.outcome.status, outcome_status::REJECTED);
    assert_eq!((d.outcome.has_grasp, d.outcome.grasp), (1, across(30.0)));
    assert_eq!(d.rejected.len(), 3);
    assert!(matches!(d.rejected[2].1, PlanError::TooWide { .. }));
    // max_attempts bounds the search.
    let one = ExecutorConfig {
        max_attempts: 1,
        ..ExecutorConfig::default()
    };
    let d = decide_one(&[across(30.0), across(54.0)], &frame, &cat, &one);
    assert!(d.command.is_none() && d.rejected.len() == 1);
}

#[test]
fn a_grasp_on_the_bare_table_falls_through_to_one_on_the_object() {
    let (depth, meta) = block_frame();
    let frame = DepthFrame::new(meta, &depth);
    let cat = Category::new("banana").unwrap();
    // 150 px right of the block: only table under it.
    let table_only = GraspRect {
        x: 470.0,
        ..across(54.0)
    };
    let cfg = ExecutorConfig::default();
    let d = decide_one(&[table_only, across(54.0)], &frame, &cat, &cfg);
    assert_eq!(d.executed, Some(1), "{:?}", d.rejected);
    match d.rejected[..] {
        [(0, PlanError::OnTable { height_mm, min_mm })] => assert!(
            height_mm.abs() < 2.0 && (min_mm - 5.0).abs() < 1e-9,
            "{height_mm} {min_mm}"
        ),
        _ => panic!("{:?}", d.rejected),
    }
    // The block's top, 30 mm up, passes; with the check off the table grasp is planned.
    let p = plan(
        &across(54.0),
        &depth,
        640,
        480,
        &meta.intrinsics,
        &cfg.planner,
        d.table
            .as_ref()
            .and_then(|t| t.as_ref().ok())
            .map(|f| &f.plane),
    )
    .unwrap();
    assert!((p.depth_m - 0.67).abs() < 1e-3);
    let off = planner_with(|p| p.min_object_height_m = 0.0);
    let d = decide_one(&[table_only], &frame, &cat, &off);
    assert!(
        d.rejected
            .iter()
            .all(|(_, e)| !matches!(e, PlanError::OnTable { .. })),
        "{:?}",
        d.rejected
    );
}

#[test]
fn the_optical_axis_is_the_fallback_when_the_fit_fails() {
    let (mut depth, meta) = block_frame();
    // Only a few valid pixels: the block's top and a ring of table around it.
    for (o, v) in depth.iter_mut().enumerate() {
        let (i, j) = ((o % 640) as i64, (o / 640) as i64);
        if (i - 320).abs() > 40 || (j - 240).abs() > 5 {
            *v = 0;
        }
    }
    let frame = DepthFrame::new(meta, &depth);
    let cfg = ExecutorConfig::default();
    let cat = Category::new("banana").unwrap();
    let d = decide_one(&[across(54.0)], &frame, &cat, &cfg);
    assert!(
        matches!(d.table, Some(Err(PlaneFitError::TooFewPoints { .. }))),
        "{:?}",
        d.table
    );
    assert_eq!(d.approach, Some(ApproachSource::OpticalAxis));
    assert!(d.command.is_some());
    // --approach optical skips the fit.
    let optical = ExecutorConfig {
        table_normal: false,
        ..ExecutorConfig::default()
    };
    let d = decide_one(&[across(54.0)], &frame, &cat, &optical);
    assert!(d.table.is_none());
    assert_eq!(d.approach, Some(ApproachSource::OpticalAxis));
}

#[test]
fn bad_input_is_a_rejection_not_a_panic() {
    let (depth, meta) = block_frame();
    let cat = Category::default();
    let cfg = ExecutorConfig::default();
    let mut robot = SimulatedRobot::default();
    let nan = GraspRect {
        x: f32::NAN,
        ..across(54.0)
    };
    let mut huge = detections(&[across(f32::INFINITY), nan]);
    huge.count = u32::MAX;
    let metas = [
        meta,
        FrameMeta {
            intrinsics: Intrinsics {
                fx: f32::NAN,
                ..meta.intrinsics
            },
            ..meta
        },
        FrameMeta {
            intrinsics: Intrinsics {
                cx: f32::INFINITY,
                ..meta.intrinsics
            },
            ..meta
        },
        // Says 640×480, carries a shorter depth plane.
        FrameMeta {
            width: 1000,
            ..meta
        },
    ];
    for m in metas {
        let frame = DepthFrame::new(m, &depth);
        for det in [huge, detections(&[nan]), GraspDetections::default()] {
            let d = decide(&det, Some(&frame), &cat, &cfg, &mut robot);
            assert_ne!(d.outcome.status, outcome_status::HIT);
        }
    }
    // No frame held.
    let d = decide(&detections(&[across(54.0)]), None, &cat, &cfg, &mut robot);
    assert_eq!(d.outcome.status, outcome_status::REJECTED);
    let d = decide(&GraspDetections::default(), None, &cat, &cfg, &mut robot);
    assert_eq!(d.outcome.status, outcome_status::NO_GRASP);
}

#[test]
fn flags_become_a_config_and_bad_ones_are_refused() {
    use clap::Parser;
    let a = Args::try_parse_from(["x", "--prefix", "p"]).unwrap();
    let c = a.config().unwrap();
    assert!(c.table_normal && c.max_attempts == 5);
    assert_eq!(c.planner.fingers, FingerConfig::default());
    for bad in [
        &["x", "--prefix", "p", "--finger-thickness", "0"][..],
        &["x", "--prefix", "p", "--collision-margin", "nan"],
        &["x", "--prefix", "p", "--max-attempts", "0"],
        &["x", "--prefix", "p", "--finger-length=-1"],
    ] {
        assert!(
            Args::try_parse_from(bad).unwrap().config().is_err(),
            "{bad:?}"
        );
    }
    let o = Args::try_parse_from(["x", "--prefix", "p", "--approach", "optical"]).unwrap();
    assert!(!o.config().unwrap().table_normal);
    assert_eq!((c.depth, c.planner.table_height_m), (DepthMode::Auto, 0.0));
    let p = "x --prefix p --depth plane --table-height -0.05".split(' ');
    let p = Args::try_parse_from(p).unwrap().config().unwrap();
    assert_eq!(
        (p.depth, p.planner.table_height_m),
        (DepthMode::Plane, -0.05)
    );
    for bad in [
        &["x", "--prefix", "p", "--table-height", "nan"][..],
        &"x --prefix p --depth plane --table-height 0.7"
            .split(' ')
            .collect::<Vec<_>>(),
        &["x", "--prefix", "p", "--depth", "sonar"],
    ] {
        let a = Args::try_parse_from(bad);
        assert!(a.is_err() || a.unwrap().config().is_err(), "{bad:?}");
    }
    // Without the plane mode, a table above the camera is no error (frames with depth).
    let f = [
        "x",
        "--prefix",
        "p",
        "--depth",
        "frame",
        "--table-height",
        "0.7",
    ];
    assert!(Args::try_parse_from(f).unwrap().config().is_ok());
}
