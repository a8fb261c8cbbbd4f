//! The synthetic table-top scene: placement, a per-pixel ray-cast render, and ground truth.
//!
//! Objects are 2.5-D (a footprint with a top-surface height), rasterised into a height grid on the
//! table; where footprints overlap the higher surface wins, which resolves occlusion by height. Each
//! pixel's ray is then marched through the grid from the tallest object's height down to the table,
//! so the tilted camera sees parallax, side walls and the inside of cups. Ground-truth grasps are the
//! objects' grasp axes projected into the image: centre and opening direction at the visible surface,
//! `w` = projected opening (object width + margin), `h` = projected jaw size.

mod grid;
mod placement;
mod render;
mod table;
mod truth;

use crate::camera::{CameraPose, Intrinsics};
use crate::Category;
use serde::{Deserialize, Serialize};
use sketchgrasp_model::grasp::Grasp;

/// The gripper's largest opening: wider grasps are not annotated.
pub const GRIPPER_MAX_OPENING_MM: f32 = 85.0;
/// The gripper's jaw size (a grasp rectangle's `h`, in millimetres on the object).
pub const JAW_SIZE_MM: f32 = 20.0;
/// Clearance added to the object's width for the opening; shrunk (down to 2 mm) near the maximum.
pub const GRASP_MARGIN_MM: f32 = 10.0;
pub(crate) const MIN_MARGIN_MM: f32 = 2.0;

/// What to generate. Sizes are in pixels; intrinsics scale with the width.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneConfig {
    pub width: u32,
    pub height: u32,
    pub min_objects: usize,
    pub max_objects: usize,
    /// Range of the camera's height above the table.
    pub camera_height_mm: [f32; 2],
    /// Range of the camera's tilt.
    pub tilt_deg: [f32; 2],
    /// Depth noise and holes at edges (off gives the exact rendered depth).
    pub depth_noise: bool,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            min_objects: 1,
            max_objects: 6,
            camera_height_mm: [600.0, 800.0],
            tilt_deg: [0.0, 15.0],
            depth_noise: true,
        }
    }
}

impl SceneConfig {
    /// The default world at another image size.
    pub fn with_size(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), SceneError> {
        let bad = |m: String| Err(SceneError::InvalidConfig(m));
        if self.width < 16 || self.height < 16 || self.width > 8192 || self.height > 8192 {
            return bad(format!(
                "image size {}x{} must be within 16..=8192 on each side",
                self.width, self.height
            ));
        }
        if self.min_objects == 0
            || self.min_objects > self.max_objects
            || self.max_objects > Category::ALL.len()
        {
            return bad(format!(
                "objects {}..={} must satisfy 1 <= min <= max <= {}",
                self.min_objects,
                self.max_objects,
                Category::ALL.len()
            ));
        }
        let [h0, h1] = self.camera_height_mm;
        if h0.is_nan() || h1.is_nan() || h0 < 300.0 || h1 < h0 || h1 > 3000.0 {
            return bad(format!(
                "camera_height_mm {h0}..{h1} must lie within 300..3000 and be ordered"
            ));
        }
        let [t0, t1] = self.tilt_deg;
        if t0.is_nan() || t1.is_nan() || t0 < 0.0 || t1 < t0 || t1 > 30.0 {
            return bad(format!(
                "tilt_deg {t0}..{t1} must lie within 0..30 and be ordered"
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    #[error("invalid scene config: {0}")]
    InvalidConfig(String),
}

/// A ground-truth grasp in the table frame, beside its image rectangle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableGrasp {
    /// Centre on the visible top surface, table frame (mm).
    pub centre_mm: [f32; 3],
    /// Unit closing axis in the table plane.
    pub closing_axis: [f32; 2],
    /// Jaw separation to open to (object width + margin).
    pub opening_mm: f32,
    /// The object's width along the closing axis.
    pub object_width_mm: f32,
}

/// One object on the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    pub category: Category,
    /// Ground-truth grasp rectangles in image pixels (θ per `model::grasp`).
    pub grasps: Vec<Grasp>,
    /// The same grasps in the table frame, index for index.
    pub table_grasps: Vec<TableGrasp>,
    /// Pose on the table: centre (table frame) and yaw of the object's long axis from +x.
    pub centre_mm: [f32; 2],
    pub yaw_deg: f32,
    pub max_height_mm: f32,
    /// Bounding box of the visible mask, `[x1, y1, x2, y2]`, continuous pixels.
    pub bbox: [f32; 4],
    pub visible_pixels: u32,
}

/// A rendered scene with its ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub width: u32,
    pub height: u32,
    /// RGB8, row-major, `3 · width · height` bytes.
    pub rgb: Vec<u8>,
    /// Depth along the optical axis in millimetres, 0 where the sensor has no reading.
    pub depth_mm: Vec<u16>,
    /// 0 = table, `i + 1` = `instances[i]`.
    pub instance_mask: Vec<u8>,
    pub instances: Vec<Instance>,
    pub intrinsics: Intrinsics,
    pub camera: CameraPose,
    pub seed: u64,
}

impl Scene {
    /// Instances of `category` in this scene.
    pub fn instances_of(&self, category: Category) -> impl Iterator<Item = &Instance> {
        self.instances
            .iter()
            .filter(move |i| i.category == category)
    }

    /// Mask value at a continuous image point (0 outside the image).
    pub fn mask_at(&self, x: f32, y: f32) -> u8 {
        if x < 0.0 || y < 0.0 || x >= self.width as f32 || y >= self.height as f32 {
            return 0;
        }
        self.instance_mask[y as usize * self.width as usize + x as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_configs_are_rejected() {
        let mut cfg = SceneConfig::with_size(4, 480);
        assert!(Scene::generate(&cfg, 0)
            .unwrap_err()
            .to_string()
            .contains("4x480"));
        cfg = SceneConfig::default();
        cfg.max_objects = 9;
        assert!(Scene::generate(&cfg, 0).is_err());
        cfg = SceneConfig::default();
        cfg.tilt_deg = [10.0, 5.0];
        assert!(Scene::generate(&cfg, 0).is_err());
    }
}
