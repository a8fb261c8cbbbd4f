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
//! A frame without depth (`has_depth == 0`: an image folder, a webcam) is planned on the table
//! plane instead ([`depth`], `--depth auto`, the default; `--depth frame|plane` forces either):
//! the plane from the hand-eye extrinsic and `--table-height`, the grasp point on it raised by
//! the query category's typical height, the fingers checked against the plane only. The outcome
//! says which (`depth_source`), and the log says so whenever it changes.
//!
//! The default driver is [`SimulatedRobot`]: for a synthetic frame it regenerates the scene from
//! the seed in the frame header and judges the grasp with the world's ground truth (is it a
//! correct grasp of an object of the sketched category: rotated Jaccard > 0.25 and angle
//! < 30°?). Frames without ground truth are executed but reported unjudged.

pub mod collision;
mod decide;
pub mod depth;
pub mod plan;
mod robot;
pub mod table;

use std::collections::VecDeque;

use anyhow::Context;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use sketchgrasp_ipc_types::{names, GraspCommand, GraspDetections, GraspOutcome, Header};
use sketchgrasp_service_runtime::{iceoryx2, log, now_ns, CommonArgs, Flow, Runtime, Wake};

pub use collision::FingerConfig;
use decide::execute;
pub use decide::{
    decide, plan_decision, respond, run_robot, Chosen, Decision, DepthFrame, Response,
};
pub use depth::{
    ray_plane, table_plane_in_camera, typical_grasp_height_m, DepthMode, FALLBACK_GRASP_HEIGHT_M,
};
pub use plan::{
    check_fingers, check_fingers_on_plane, plan, plan_on_plane, ApproachSource, PlanError,
    PlannedGrasp, PlannerConfig,
};
pub use robot::{FrameContext, RobotDriver, SimulatedRobot};
pub use table::{fit_table, Plane, PlaneFit, PlaneFitConfig, PlaneFitError};

const NAME: &str = "grasp-executor";

/// grasp/detections -> grasp/command + grasp/outcome
#[derive(clap::Parser, Clone, Debug)]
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
    /// Where grasp depth comes from: the frame's depth image, or the table plane (the camera ray
    /// through the grasp's centre meets `--table-height` raised by the sketched category's
    /// typical height; fingers checked against the plane only); `auto`: the frame's depth when
    /// its header says it has one, the plane otherwise.
    #[arg(long, value_enum, default_value_t = DepthMode::Auto)]
    pub depth: DepthMode,
    /// The table surface's height in the robot base frame (its z, base z up), metres, for
    /// planning without depth. 0 is the synthetic world's table with the default extrinsic.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub table_height: f64,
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
        if !self.table_height.is_finite() || self.table_height.abs() > 10.0 {
            anyhow::bail!(
                "--table-height {}: expected metres in -10..=10",
                self.table_height
            );
        }
        let t_base_from_camera = parse_extrinsic(&self.t_base_camera)?;
        if self.depth == DepthMode::Plane
            && table_plane_in_camera(&t_base_from_camera, self.table_height).is_none()
        {
            anyhow::bail!(
                "--depth plane: --t-base-camera puts the camera at z {:.3} m, not above --table-height {}",
                t_base_from_camera.translation.vector.z,
                self.table_height
            );
        }
        Ok(ExecutorConfig {
            planner: PlannerConfig {
                t_base_from_camera,
                pre_grasp_offset_m: self.pre_grasp_offset,
                gripper_max_opening_m: self.max_opening,
                min_object_height_m: self.min_object_height,
                table_height_m: self.table_height,
                fingers,
            },
            plane: PlaneFitConfig::default(),
            table_normal: self.approach == ApproachMode::Table,
            max_attempts: self.max_attempts,
            depth: self.depth,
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
    /// Where a frame's grasp depth comes from: its depth image or the configured table plane.
    pub depth: DepthMode,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self {
            planner: PlannerConfig::default(),
            plane: PlaneFitConfig::default(),
            table_normal: true,
            max_attempts: 5,
            depth: DepthMode::Auto,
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
    let p = &cfg.planner;
    if cfg.depth == DepthMode::Auto
        && table_plane_in_camera(&p.t_base_from_camera, p.table_height_m).is_none()
    {
        log!(
            NAME,
            "the camera is not above --table-height {}: frames without depth will be rejected",
            p.table_height_m
        );
    }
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

#[cfg(test)]
mod depth_tests;
#[cfg(test)]
mod tests;
