//! One detections message from grasps to a decision: the frame's depth or the configured table
//! plane ([`crate::depth`]), the table fit, the grasps walked best first through the planner's
//! checks, the command and outcome that go out.

use crate::*;
use sketchgrasp_ipc_types::{
    depth_source, outcome_status, split_frame, Category, FrameMeta, GraspCommand, GraspDetections,
    GraspOutcome, GraspRect, Header, Stage,
};
use sketchgrasp_service_runtime::{iceoryx2, log, StampExt};

/// A frame's depth as the executor sees it.
pub struct DepthFrame<'a> {
    pub meta: FrameMeta,
    pub depth_mm: &'a [u16],
}

impl<'a> DepthFrame<'a> {
    pub fn new(meta: FrameMeta, depth_mm: &'a [u16]) -> Self {
        Self { meta, depth_mm }
    }
}

/// What the executor decided for one detections message.
#[derive(Debug)]
pub struct Decision {
    /// The command for the robot, when a grasp survived.
    pub command: Option<GraspCommand>,
    pub outcome: GraspOutcome,
    /// The frame's table fit (`None` when no frame, the table normal is off, or the frame was
    /// planned on the configured table plane: `outcome.depth_source` is `PLANE`).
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
    let (mut d, chosen) = plan_decision(det, frame, category, cfg);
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

/// [`decide`] up to the robot: the command, and the grasp for the robot to execute. `category`
/// is the query's: without depth it gives the grasp height ([`crate::depth`]).
pub fn plan_decision(
    det: &GraspDetections,
    frame: Option<&DepthFrame<'_>>,
    category: &Category,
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
    let on_plane = frame.is_some_and(|f| cfg.depth.uses_plane(f.meta.has_depth));
    if on_plane {
        d.outcome.depth_source = depth_source::PLANE;
    }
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
    // Without depth: the configured table, the grasp at the category's typical height.
    let configured = on_plane.then(|| {
        let p = &cfg.planner;
        (
            table_plane_in_camera(&p.t_base_from_camera, p.table_height_m),
            typical_grasp_height_m(category.as_str()),
        )
    });
    if cfg.table_normal && !on_plane {
        d.table = Some(fit_table(f.depth_mm, w, h, k, &cfg.plane));
    }
    let plane = match &d.table {
        Some(Ok(fit)) => Some(fit.plane),
        _ => None,
    };
    let fingers = &cfg.planner.fingers;
    for (rank, g) in grasps.iter().enumerate().take(cfg.max_attempts.max(1)) {
        let planned = match configured {
            None => plan(g, f.depth_mm, w, h, k, &cfg.planner, plane.as_ref())
                .and_then(|p| check_fingers(&p, f.depth_mm, w, h, k, fingers).map(|()| p)),
            Some((None, _)) => Err(PlanError::NoTablePlane),
            Some((Some(table), height)) => {
                plan_on_plane(g, k, &cfg.planner, &table, height, cfg.table_normal)
                    .and_then(|p| check_fingers_on_plane(&p, &table, fingers).map(|()| p))
            }
        };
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
pub(crate) fn execute(
    h: &Header,
    det: &GraspDetections,
    frame: Option<&iceoryx2::sample::Sample<iceoryx2::service::ipc::Service, [u8], Header>>,
    t: u64,
    cfg: &ExecutorConfig,
    robot: &mut SimulatedRobot,
    last_source: &mut Option<(ApproachSource, u32)>,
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
    // Say which depth and approach are in use when they change (not every frame).
    let d = &r.decision;
    let now = d.approach.map(|a| (a, d.outcome.depth_source));
    if now.is_some() && now != *last_source {
        match &d.table {
            _ if d.outcome.depth_source == depth_source::PLANE => {
                let p = &cfg.planner;
                let category = match h.category.as_str() {
                    "" => "no category",
                    c => c,
                };
                log!(
                    NAME,
                    "frame {}: depth from the table plane ({}): base z {:.3} m, the camera {:.3} m above it; grasp points at the query category's height ({category}: {:.0} mm), approach {}",
                    h.seq,
                    if cfg.depth == DepthMode::Plane { "--depth plane" } else { "the frame has no depth" },
                    p.table_height_m,
                    p.t_base_from_camera.translation.vector.z - p.table_height_m,
                    typical_grasp_height_m(h.category.as_str()) * 1e3,
                    match d.approach {
                        Some(ApproachSource::TableNormal) => "against its normal",
                        _ => "along the optical axis (--approach optical)",
                    },
                )
            }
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
        *last_source = now;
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
    let (mut decision, chosen) = plan_decision(det, frame, &h.category, cfg);
    let mut header = *h;
    header.mark_stage(Stage::GraspExecutor, t);
    if let Some(command) = &decision.command {
        send_command(&header, command)?;
    }
    if let (Some(chosen), Some(f)) = (chosen, frame) {
        run_robot(&mut decision, &chosen, &f.meta, &h.category, robot);
    }
    Ok(Response { decision, header })
}
