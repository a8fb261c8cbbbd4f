//! The robot the executor hands a planned grasp to, and the simulated one that judges it with the
//! synthetic world's ground truth.

use crate::*;
use sketchgrasp_ipc_types::{frame_source, outcome_status, Category, FrameMeta, GraspRect};
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_service_runtime::log;
use sketchgrasp_world::{Scene, SceneConfig};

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
        let grasp = Grasp::from(*g);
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
