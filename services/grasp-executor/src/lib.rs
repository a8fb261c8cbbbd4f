//! The grasp executor process: takes the top grasp of each `grasp/detections` message, finds the
//! frame it was detected on (held from `camera/frame`), deprojects it into a 3D grasp pose in
//! the robot base frame ([`plan`]), publishes it on `grasp/command`, hands it to a
//! [`RobotDriver`], and publishes the result on `grasp/outcome`.
//!
//! The default driver is [`SimulatedRobot`]: for a synthetic frame it regenerates the scene from
//! the seed in the frame header and judges the grasp with the world's ground truth (is it a
//! correct grasp of an object of the sketched category: rotated Jaccard > 0.25 and angle
//! < 30°?). Frames without ground truth are executed but reported unjudged.

pub mod plan;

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

pub use plan::{plan, PlanError, PlannedGrasp, PlannerConfig};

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
    let cfg = PlannerConfig {
        t_base_from_camera: parse_extrinsic(&args.t_base_camera)?,
        pre_grasp_offset_m: args.pre_grasp_offset,
        gripper_max_opening_m: args.max_opening,
    };
    let mut robot = SimulatedRobot::default();
    let rt = Runtime::new(&args.common.prefix, args.common.node_name(NAME))?;
    let detections = rt.input::<GraspDetections>(names::GRASP_DETECTIONS)?;
    let frames = rt.slice_input::<u8>(names::CAMERA_FRAME)?;
    let commands = rt.output::<GraspCommand>(names::GRASP_COMMAND)?;
    let outcomes = rt.output::<GraspOutcome>(names::GRASP_OUTCOME)?;
    log!(NAME, "grasp-executor ready");
    type FrameSample = iceoryx2::sample::Sample<iceoryx2::service::ipc::Service, [u8], Header>;
    let mut held: VecDeque<FrameSample> = VecDeque::new();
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

#[allow(clippy::too_many_arguments)]
fn execute(
    h: &Header,
    det: &GraspDetections,
    frame: Option<&iceoryx2::sample::Sample<iceoryx2::service::ipc::Service, [u8], Header>>,
    t: u64,
    cfg: &PlannerConfig,
    robot: &mut SimulatedRobot,
    commands: &sketchgrasp_service_runtime::Output<GraspCommand>,
    outcomes: &sketchgrasp_service_runtime::Output<GraspOutcome>,
) -> anyhow::Result<()> {
    let mut outcome = GraspOutcome::default();
    let mut command = GraspCommand::default();
    match (det.as_slice().first(), frame) {
        (None, _) => outcome.status = outcome_status::NO_GRASP,
        (Some(_), None) => {
            log!(NAME, "frame {}: its camera frame is no longer held", h.seq);
            outcome.status = outcome_status::REJECTED;
        }
        (Some(g), Some(f)) => {
            outcome.has_grasp = 1;
            outcome.grasp = *g;
            let meta = f.user_header().frame;
            let (w, hh) = (meta.width as usize, meta.height as usize);
            let (_, depth) = split_frame(f.payload(), w, hh)?;
            match plan(g, depth, w, hh, &meta.intrinsics, cfg) {
                Ok(p) => {
                    let q = p.t_base_from_tool.rotation;
                    let tr = p.t_base_from_tool.translation.vector;
                    command = GraspCommand {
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
                    };
                    outcome.width_m = p.width_m as f32;
                    let ctx = FrameContext {
                        meta: &meta,
                        category: &h.category,
                    };
                    let (status, grasped) = robot.execute(g, &p, &ctx);
                    outcome.status = status;
                    outcome.grasped_category = grasped;
                }
                Err(e) => {
                    log!(NAME, "frame {}: grasp rejected: {e}", h.seq);
                    outcome.status = outcome_status::REJECTED;
                }
            }
        }
    }
    let mut header = *h;
    header.mark_received(Stage::GraspExecutor, t);
    header.mark_computed(Stage::GraspExecutor);
    if command.valid == 1 {
        let mut s = commands.publisher.loan_uninit()?.write_payload(command);
        *s.user_header_mut() = header;
        s.user_header_mut().mark_published(Stage::GraspExecutor);
        s.send()?;
        commands.notify()?;
    }
    let mut s = outcomes.publisher.loan_uninit()?.write_payload(outcome);
    *s.user_header_mut() = header;
    s.user_header_mut().mark_published(Stage::GraspExecutor);
    s.send()?;
    outcomes.notify()?;
    Ok(())
}
