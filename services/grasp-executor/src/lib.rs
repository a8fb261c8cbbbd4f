//! The grasp executor process: for each `grasp/detections` message it finds the frame the
//! grasps were detected on (held from `camera/frame`), fits the table plane to that frame's
//! depth ([`table`]), and walks the grasps best first (up to `--max-attempts`): each is
//! deprojected into a 3D pose in the robot base frame, approaching against the table normal
//! (the optical axis when the fit fails) ([`plan`]), and rejected when it is too wide, has no
//! depth, stands on the bare table (nothing between the jaws rises `--min-object-height` above
//! the fitted plane), or its finger boxes meet the depth point cloud ([`collision`], parry3d). The
//! grasp point's depth comes from the middle of the rectangle, between the jaws. The first
//! grasp that survives is published on `grasp/command`, handed to a [`RobotDriver`], and the
//! result published on `grasp/outcome`; when every attempt is rejected the outcome is
//! `REJECTED` (with the top grasp) and the log names each reason. A bad message is logged and
//! the service carries on.
//!
//! The default driver is [`SimulatedRobot`]: for a synthetic frame it regenerates the scene from
//! the seed in the frame header and judges the grasp with the world's ground truth (is it a
//! correct grasp of an object of the sketched category: rotated Jaccard > 0.25 and angle
//! < 30°?). Frames without ground truth are executed but reported unjudged.

pub mod collision;
pub mod plan;
pub mod table;

use std::collections::VecDeque;

use anyhow::Context;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use sketchgrasp_ipc_types::{
    frame_source, names, outcome_status, split_frame, Category, FrameMeta, GraspCommand,
    GraspDetections, GraspOutcome, GraspRect, Header, Stage,
};
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_service_runtime::{
    iceoryx2, log, now_ns, CommonArgs, Flow, Runtime, StampExt, Wake,
};
use sketchgrasp_world::{Scene, SceneConfig};

pub use collision::FingerConfig;
pub use plan::{check_fingers, plan, ApproachSource, PlanError, PlannedGrasp, PlannerConfig};
pub use table::{fit_table, Plane, PlaneFit, PlaneFitConfig, PlaneFitError};

const NAME: &str = "grasp-executor";

#[derive(clap::Parser, Clone, Debug)]
#[command(
    name = "sketchgrasp-grasp-executor",
    about = "grasp/detections -> grasp/command + grasp/outcome"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Hand-eye extrinsic base ← camera: `x,y,z,qx,qy,qz,qw` (metres, unit quaternion).
    #[arg(long, default_value = "0.5,0,0.7,1,0,0,0")]
    pub t_base_camera: String,
    /// Pre-grasp back-off along the approach, metres.
    #[arg(long, default_value_t = 0.10)]
    pub pre_grasp_offset: f64,
    /// Largest gripper opening, metres.
    #[arg(long, default_value_t = 0.085)]
    pub max_opening: f64,
    /// Approach direction: against the fitted table normal (falls back to the optical axis when
    /// the fit fails) or always along the optical axis.
    #[arg(long, value_enum, default_value_t = ApproachMode::Table)]
    pub approach: ApproachMode,
    /// With a table plane, grasp rectangles standing lower than this above it are the bare table
    /// and are skipped, metres (0 turns the check off).
    #[arg(long, default_value_t = 0.005)]
    pub min_object_height: f64,
    /// Grasps tried, best first, before the frame's outcome is REJECTED.
    #[arg(long, default_value_t = 5)]
    pub max_attempts: usize,
    /// Finger size along the closing axis, metres.
    #[arg(long, default_value_t = 0.010)]
    pub finger_thickness: f64,
    /// Finger size along the jaw, metres.
    #[arg(long, default_value_t = 0.020)]
    pub finger_depth: f64,
    /// Finger length along the approach, metres.
    #[arg(long, default_value_t = 0.050)]
    pub finger_length: f64,
    /// How far the fingertips go past the grasp point, metres (kept above the table).
    #[arg(long, default_value_t = 0.015)]
    pub finger_insertion: f64,
    /// Cloud points closer than this to a finger collide, metres.
    #[arg(long, default_value_t = 0.003)]
    pub collision_margin: f64,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ApproachMode {
    Table,
    Optical,
}

impl Args {
    /// The executor settings these flags describe.
    pub fn config(&self) -> anyhow::Result<ExecutorConfig> {
        let fingers = FingerConfig {
            thickness_m: self.finger_thickness,
            depth_m: self.finger_depth,
            length_m: self.finger_length,
            insertion_m: self.finger_insertion,
            margin_m: self.collision_margin,
            ..FingerConfig::default()
        };
        for (name, v, zero_ok) in [
            ("--finger-thickness", fingers.thickness_m, false),
            ("--finger-depth", fingers.depth_m, false),
            ("--finger-length", fingers.length_m, false),
            ("--finger-insertion", fingers.insertion_m, true),
            ("--collision-margin", fingers.margin_m, true),
            ("--pre-grasp-offset", self.pre_grasp_offset, true),
            ("--max-opening", self.max_opening, false),
            ("--min-object-height", self.min_object_height, true),
        ] {
            if !v.is_finite() || v < 0.0 || (v == 0.0 && !zero_ok) || v > 1.0 {
                anyhow::bail!(
                    "{name} {v}: expected metres in {}..=1",
                    if zero_ok { "0" } else { "(0" }
                );
            }
        }
        if self.max_attempts == 0 {
            anyhow::bail!("--max-attempts must be at least 1");
        }
        Ok(ExecutorConfig {
            planner: PlannerConfig {
                t_base_from_camera: parse_extrinsic(&self.t_base_camera)?,
                pre_grasp_offset_m: self.pre_grasp_offset,
                gripper_max_opening_m: self.max_opening,
                min_object_height_m: self.min_object_height,
                fingers,
            },
            plane: PlaneFitConfig::default(),
            table_normal: self.approach == ApproachMode::Table,
            max_attempts: self.max_attempts,
        })
    }
}

/// Everything the executor decides with.
#[derive(Clone, Debug)]
pub struct ExecutorConfig {
    pub planner: PlannerConfig,
    pub plane: PlaneFitConfig,
    /// Approach against the table normal when the plane fit succeeds.
    pub table_normal: bool,
    /// Grasps tried, best first.
    pub max_attempts: usize,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self {
            planner: PlannerConfig::default(),
            plane: PlaneFitConfig::default(),
            table_normal: true,
            max_attempts: 5,
        }
    }
}

/// Parses `x,y,z,qx,qy,qz,qw`.
pub fn parse_extrinsic(s: &str) -> anyhow::Result<Isometry3<f64>> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("extrinsic {s:?}: expected 7 numbers x,y,z,qx,qy,qz,qw"))?;
    if v.len() != 7 {
        anyhow::bail!(
            "extrinsic {s:?}: expected 7 numbers x,y,z,qx,qy,qz,qw, got {}",
            v.len()
        );
    }
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    if q.norm().is_nan() || q.norm() <= 1e-9 {
        anyhow::bail!("extrinsic {s:?}: the quaternion is zero");
    }
    Ok(Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// What the executor knows about the frame a grasp was detected on.
pub struct FrameContext<'a> {
    pub meta: &'a FrameMeta,
    pub category: &'a Category,
}

/// A robot: executes a planned grasp and says how it went.
pub trait RobotDriver {
    /// Returns one of [`outcome_status`] and the category of what was grasped, if known.
    fn execute(
        &mut self,
        grasp: &GraspRect,
        planned: &PlannedGrasp,
        frame: &FrameContext<'_>,
    ) -> (u32, Category);
}

/// The simulated robot: success from the synthetic world's ground truth.
#[derive(Default)]
pub struct SimulatedRobot {
    cache: Option<(u64, u32, u32, Scene)>,
}

impl SimulatedRobot {
    fn scene(&mut self, meta: &FrameMeta) -> anyhow::Result<&Scene> {
        let key = (meta.scene_seed, meta.scene_width, meta.scene_height);
        let hit = matches!(&self.cache, Some((s, w, h, _)) if (*s, *w, *h) == key);
        if !hit {
            let config = SceneConfig::with_size(meta.scene_width, meta.scene_height);
            let scene = Scene::generate(&config, meta.scene_seed)?;
            self.cache = Some((key.0, key.1, key.2, scene));
        }
        Ok(&self.cache.as_ref().expect("filled above").3)
    }
}

impl RobotDriver for SimulatedRobot {
    fn execute(
        &mut self,
        g: &GraspRect,
        _planned: &PlannedGrasp,
        frame: &FrameContext<'_>,
    ) -> (u32, Category) {
        if frame.meta.source != frame_source::SYNTHETIC {
            return (outcome_status::UNJUDGED, Category::default());
        }
        let scene = match self.scene(frame.meta) {
            Ok(s) => s,
            Err(e) => {
                log!(
                    NAME,
                    "cannot regenerate scene {}: {e:#}",
                    frame.meta.scene_seed
                );
                return (outcome_status::UNJUDGED, Category::default());
            }
        };
        let grasp = Grasp {
            x: g.x,
            y: g.y,
            w: g.w,
            h: g.h,
            theta_deg: g.theta_deg,
            score: g.score,
        };
        let under = scene.mask_at(g.x, g.y) as usize;
        let grasped = under
            .checked_sub(1)
            .and_then(|i| scene.instances.get(i))
            .and_then(|inst| Category::new(inst.category.name()))
            .unwrap_or_default();
        let status = match sketchgrasp_world::Category::from_name(frame.category.as_str()) {
            Ok(c) if sketchgrasp_world::is_correct(&grasp, scene, c) => outcome_status::HIT,
            Ok(_) => outcome_status::MISS,
            Err(_) => outcome_status::UNJUDGED,
        };
        (status, grasped)
    }
}

/// Frames held for matching detections to their depth (the service admits 4 borrowed samples).
const HELD_FRAMES: usize = 3;

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = args.config()?;
    let mut robot = SimulatedRobot::default();
    let rt = Runtime::new(&args.common.prefix, args.common.node_name(NAME))?;
    let detections = rt.input::<GraspDetections>(names::GRASP_DETECTIONS)?;
    let frames = rt.slice_input::<u8>(names::CAMERA_FRAME)?;
    let commands = rt.output::<GraspCommand>(names::GRASP_COMMAND)?;
    let outcomes = rt.output::<GraspOutcome>(names::GRASP_OUTCOME)?;
    log!(NAME, "grasp-executor ready");
    type FrameSample = iceoryx2::sample::Sample<iceoryx2::service::ipc::Service, [u8], Header>;
    let mut held: VecDeque<FrameSample> = VecDeque::new();
    let mut last_source = None;
    // Peers re-deliver their history to this (re)started stage; see Runtime::announce_ready.
    rt.announce_ready();
    rt.run(&[frames.wait(), detections.wait()], None, |wake| {
        match wake {
            Wake::Input(0) => {
                while let Ok(Some(f)) = frames.subscriber.receive() {
                    if held.len() == HELD_FRAMES {
                        held.pop_front();
                    }
                    held.push_back(f);
                }
            }
            Wake::Input(1) => {
                while let Ok(Some(d)) = detections.subscriber.receive() {
                    let t = now_ns();
                    let h = *d.user_header();
                    let frame = held.iter().rev().find(|f| f.user_header().seq == h.seq);
                    if let Err(e) = execute(
                        &h,
                        d.payload(),
                        frame,
                        t,
                        &cfg,
                        &mut robot,
                        &mut last_source,
                        &commands,
                        &outcomes,
                    ) {
                        log!(NAME, "frame {}: {e:#}", h.seq);
                    }
                }
            }
            _ => {}
        }
        Flow::Continue
    })?;
    Ok(())
}

/// A frame's depth as the executor sees it.
pub struct DepthFrame<'a> {
    pub meta: FrameMeta,
    pub depth_mm: &'a [u16],
}

/// What the executor decided for one detections message.
#[derive(Debug)]
pub struct Decision {
    /// The command for the robot, when a grasp survived.
    pub command: Option<GraspCommand>,
    pub outcome: GraspOutcome,
    /// The frame's table fit (`None` when no frame, or the table normal is off).
    pub table: Option<Result<PlaneFit, PlaneFitError>>,
    pub approach: Option<ApproachSource>,
    /// Rejected grasps before the one executed (or all tried): rank and reason.
    pub rejected: Vec<(usize, PlanError)>,
    /// Rank of the executed grasp.
    pub executed: Option<usize>,
}

/// Decides one detections message: plane fit, grasps best first, collision check, robot.
/// Never panics on bad input; a bad grasp is a rejection.
pub fn decide(
    det: &GraspDetections,
    frame: Option<&DepthFrame<'_>>,
    category: &Category,
    cfg: &ExecutorConfig,
    robot: &mut dyn RobotDriver,
) -> Decision {
    let (mut d, chosen) = plan_decision(det, frame, cfg);
    if let (Some(chosen), Some(f)) = (chosen, frame) {
        run_robot(&mut d, &chosen, &f.meta, category, robot);
    }
    d
}

/// The grasp a decision executes, as planned.
pub struct Chosen {
    pub grasp: GraspRect,
    pub planned: PlannedGrasp,
}

/// [`decide`] up to the robot: the command, and the grasp for the robot to execute.
pub fn plan_decision(
    det: &GraspDetections,
    frame: Option<&DepthFrame<'_>>,
    cfg: &ExecutorConfig,
) -> (Decision, Option<Chosen>) {
    let mut d = Decision {
        command: None,
        outcome: GraspOutcome::default(),
        table: None,
        approach: None,
        rejected: Vec::new(),
        executed: None,
    };
    let grasps = det.as_slice();
    let Some(top) = grasps.first() else {
        d.outcome.status = outcome_status::NO_GRASP;
        return (d, None);
    };
    d.outcome.has_grasp = 1;
    d.outcome.grasp = *top;
    d.outcome.status = outcome_status::REJECTED;
    let Some(f) = frame else {
        return (d, None);
    };
    let (w, h, k) = (
        f.meta.width as usize,
        f.meta.height as usize,
        &f.meta.intrinsics,
    );
    if cfg.table_normal {
        d.table = Some(fit_table(f.depth_mm, w, h, k, &cfg.plane));
    }
    let plane = match &d.table {
        Some(Ok(fit)) => Some(fit.plane),
        _ => None,
    };
    for (rank, g) in grasps.iter().enumerate().take(cfg.max_attempts.max(1)) {
        let planned = plan(g, f.depth_mm, w, h, k, &cfg.planner, plane.as_ref())
            .and_then(|p| check_fingers(&p, f.depth_mm, w, h, k, &cfg.planner.fingers).map(|()| p));
        let p = match planned {
            Ok(p) => p,
            Err(e) => {
                d.rejected.push((rank, e));
                continue;
            }
        };
        d.approach = Some(p.approach_source);
        d.executed = Some(rank);
        let q = p.t_base_from_tool.rotation;
        let tr = p.t_base_from_tool.translation.vector;
        d.command = Some(GraspCommand {
            valid: 1,
            _reserved: 0,
            position_base_m: [tr.x, tr.y, tr.z],
            orientation_base_xyzw: [q.i, q.j, q.k, q.w],
            pre_grasp_base_m: [
                p.pre_grasp_base_m.x,
                p.pre_grasp_base_m.y,
                p.pre_grasp_base_m.z,
            ],
            approach_base: [p.approach_base.x, p.approach_base.y, p.approach_base.z],
            width_m: p.width_m,
            grasp: *g,
        });
        d.outcome.grasp = *g;
        d.outcome.width_m = p.width_m as f32;
        return (
            d,
            Some(Chosen {
                grasp: *g,
                planned: p,
            }),
        );
    }
    (d, None)
}

/// Executes the chosen grasp on the robot and records how it went in the decision's outcome.
pub fn run_robot(
    d: &mut Decision,
    chosen: &Chosen,
    meta: &FrameMeta,
    category: &Category,
    robot: &mut dyn RobotDriver,
) {
    let ctx = FrameContext { meta, category };
    let (status, grasped) = robot.execute(&chosen.grasp, &chosen.planned, &ctx);
    d.outcome.status = status;
    d.outcome.grasped_category = grasped;
}

#[allow(clippy::too_many_arguments)]
fn execute(
    h: &Header,
    det: &GraspDetections,
    frame: Option<&iceoryx2::sample::Sample<iceoryx2::service::ipc::Service, [u8], Header>>,
    t: u64,
    cfg: &ExecutorConfig,
    robot: &mut SimulatedRobot,
    last_source: &mut Option<ApproachSource>,
    commands: &sketchgrasp_service_runtime::Output<GraspCommand>,
    outcomes: &sketchgrasp_service_runtime::Output<GraspOutcome>,
) -> anyhow::Result<()> {
    let view = match frame {
        Some(f) => {
            let meta = f.user_header().frame;
            let (_, depth) = split_frame(f.payload(), meta.width as usize, meta.height as usize)?;
            Some(DepthFrame {
                meta,
                depth_mm: depth,
            })
        }
        None => {
            if !det.as_slice().is_empty() {
                log!(NAME, "frame {}: its camera frame is no longer held", h.seq);
            }
            None
        }
    };
    let r = respond(
        h,
        t,
        det,
        view.as_ref(),
        cfg,
        robot,
        &mut |header, command| {
            let mut s = commands.publisher.loan_uninit()?.write_payload(*command);
            *s.user_header_mut() = *header;
            s.send()?;
            commands.notify()?;
            Ok(())
        },
    )?;
    // Say which approach is in use when it changes (not every frame).
    let d = &r.decision;
    if d.approach.is_some() && d.approach != *last_source {
        match &d.table {
            Some(Ok(fit)) => log!(
                NAME,
                "frame {}: approach against the table normal (tilt {:.1}°, {} of {} points, rms {:.1} mm)",
                h.seq,
                fit.plane.tilt_deg(),
                fit.inliers,
                fit.points,
                fit.rms_m * 1e3
            ),
            Some(Err(e)) => log!(NAME, "frame {}: approach along the optical axis: {e}", h.seq),
            None => log!(NAME, "frame {}: approach along the optical axis (--approach optical)", h.seq),
        }
        *last_source = d.approach;
    }
    if d.executed.is_none() {
        for (rank, e) in &d.rejected {
            log!(NAME, "frame {}: grasp #{rank} rejected: {e}", h.seq);
        }
    }
    let mut s = outcomes.publisher.loan_uninit()?.write_payload(d.outcome);
    *s.user_header_mut() = r.header;
    s.send()?;
    outcomes.notify()?;
    Ok(())
}

/// What the executor sends for one detections message: its decision and the header both its
/// messages carry.
pub struct Response {
    pub decision: Decision,
    pub header: Header,
}

/// One detections message (received at `t`) → the decision, its command handed to
/// `send_command` before the robot executes it, and the header of both messages. The
/// executor's stage ends when the decision is out: its stamps are taken before the robot runs
/// (seconds on a real arm; the simulated robot regenerates the scene to judge the grasp), so
/// robot time is not counted as pipeline latency.
pub fn respond(
    h: &Header,
    t: u64,
    det: &GraspDetections,
    frame: Option<&DepthFrame<'_>>,
    cfg: &ExecutorConfig,
    robot: &mut dyn RobotDriver,
    send_command: &mut dyn FnMut(&Header, &GraspCommand) -> anyhow::Result<()>,
) -> anyhow::Result<Response> {
    let (mut decision, chosen) = plan_decision(det, frame, cfg);
    let mut header = *h;
    header.mark_received(Stage::GraspExecutor, t);
    header.mark_computed(Stage::GraspExecutor);
    header.mark_published(Stage::GraspExecutor);
    if let Some(command) = &decision.command {
        send_command(&header, command)?;
    }
    if let (Some(chosen), Some(f)) = (chosen, frame) {
        run_robot(&mut decision, &chosen, &f.meta, &h.category, robot);
    }
    Ok(Response { decision, header })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use sketchgrasp_ipc_types::{Intrinsics, MAX_DETECTIONS};

    fn rect(g: &Grasp) -> GraspRect {
        GraspRect {
            x: g.x,
            y: g.y,
            w: g.w,
            h: g.h,
            theta_deg: g.theta_deg,
            score: g.score,
        }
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
        let k = s.intrinsics;
        let meta = FrameMeta {
            width: s.width,
            height: s.height,
            intrinsics: Intrinsics {
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            },
            source: frame_source::SYNTHETIC,
            has_depth: 1,
            scene_seed: seed,
            scene_width: cfg.width,
            scene_height: cfg.height,
        };
        (s, meta)
    }

    #[test]
    fn synthetic_frames_give_valid_commands_against_the_table_normal() {
        let cfg = ExecutorConfig::default();
        let mut robot = SimulatedRobot::default();
        let (mut executed, mut hits, mut tried) = (0, 0, 0);
        for seed in 0..6u64 {
            let (scene, meta) = synthetic(seed);
            let frame = DepthFrame {
                meta,
                depth_mm: &scene.depth_mm,
            };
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
                let rel =
                    (cmd.width_m * 1000.0 - tg.opening_mm as f64).abs() / tg.opening_mm as f64;
                assert!(rel < 0.05, "width {} vs {}", cmd.width_m, tg.opening_mm);
                if d.outcome.status == outcome_status::HIT {
                    hits += 1;
                }
            }
        }
        eprintln!(
            "ground-truth grasps: {executed} of {tried} pass the collision check, {hits} hits"
        );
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
                    let top =
                        plan::top_height_m(&rect(g), &scene.depth_mm, 320, 240, &k, &fit.plane);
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
        let frame = DepthFrame {
            meta,
            depth_mm: &depth,
        };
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
        let frame = DepthFrame {
            meta,
            depth_mm: &depth,
        };
        let cfg = ExecutorConfig::default();
        let mut robot = SimulatedRobot::default();
        let cat = Category::new("banana").unwrap();
        // 30 px at 0.67 m ≈ 3.4 cm: narrower than the 4 cm block; 54 px ≈ 6 cm clears it.
        let d = decide(
            &detections(&[across(30.0), across(54.0)]),
            Some(&frame),
            &cat,
            &cfg,
            &mut robot,
        );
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
        let d = decide(
            &detections(&[across(30.0), across(54.0)]),
            Some(&frame),
            &cat,
            &one,
            &mut robot,
        );
        assert!(d.command.is_none() && d.rejected.len() == 1);
    }

    #[test]
    fn a_grasp_on_the_bare_table_falls_through_to_one_on_the_object() {
        let (depth, meta) = block_frame();
        let frame = DepthFrame {
            meta,
            depth_mm: &depth,
        };
        let cat = Category::new("banana").unwrap();
        let mut robot = SimulatedRobot::default();
        // 150 px right of the block: only table under it.
        let table_only = GraspRect {
            x: 470.0,
            ..across(54.0)
        };
        let cfg = ExecutorConfig::default();
        let d = decide(
            &detections(&[table_only, across(54.0)]),
            Some(&frame),
            &cat,
            &cfg,
            &mut robot,
        );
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
        let off = ExecutorConfig {
            planner: PlannerConfig {
                min_object_height_m: 0.0,
                ..PlannerConfig::default()
            },
            ..ExecutorConfig::default()
        };
        let d = decide(
            &detections(&[table_only]),
            Some(&frame),
            &cat,
            &off,
            &mut robot,
        );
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
        let frame = DepthFrame {
            meta,
            depth_mm: &depth,
        };
        let cfg = ExecutorConfig::default();
        let cat = Category::new("banana").unwrap();
        let d = decide(
            &detections(&[across(54.0)]),
            Some(&frame),
            &cat,
            &cfg,
            &mut SimulatedRobot::default(),
        );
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
        let d = decide(
            &detections(&[across(54.0)]),
            Some(&frame),
            &cat,
            &optical,
            &mut SimulatedRobot::default(),
        );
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
            let frame = DepthFrame {
                meta: m,
                depth_mm: &depth,
            };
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
    }
}
