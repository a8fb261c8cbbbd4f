//! The 2.5-D object models: per category a footprint in the object's own frame with a top-surface
//! height, a part label for colouring, and the grasp axes a person would annotate.
//!
//! Object frame: millimetres, `u` along the object's long axis, `v` across it, z up from the table.
//! Sizes follow DESIGN §5 (real-world sizes, so grasp widths in millimetres are meaningful).

mod albedo;
mod footprint;
mod grasps;
mod random;

use crate::Category;

/// A grasp axis in the object frame: the closing axis passes through `(u, v)` at `axis_rad`
/// (from +u towards +v) and the object is `width_mm` wide along it there.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LocalGrasp {
    pub u: f32,
    pub v: f32,
    pub axis_rad: f32,
    pub width_mm: f32,
}

#[derive(Clone, Debug)]
enum Shape {
    Apple {
        r: f32,
        squash: f32,
        stem: [f32; 2],
        leaf: Option<f32>,
    },
    Banana {
        phi: f32,
        radius: f32,
        r0: f32,
        cy: f32,
    },
    Cup {
        r: f32,
        wall: f32,
        h: f32,
        handle_len: f32,
        handle_w: f32,
        striped: bool,
    },
    Knife {
        len: f32,
        handle_len: f32,
        handle_w: f32,
        handle_h: f32,
        blade_w: f32,
        wooden: bool,
    },
    Mouse {
        len: f32,
        w: f32,
        h: f32,
    },
    Screwdriver {
        len: f32,
        handle_len: f32,
        handle_r: f32,
        shaft_r: f32,
        flat_tip: bool,
        grip_band: bool,
    },
    Toothbrush {
        len: f32,
        handle_w: f32,
        neck_w: f32,
        head_w: f32,
        head_len: f32,
    },
    Toothpaste {
        len: f32,
        cap_len: f32,
        cap_r: f32,
        w0: f32,
        w1: f32,
        h0: f32,
    },
}

/// One object instance's model: shape parameters and colours.
#[derive(Clone, Debug)]
pub(crate) struct ObjectModel {
    pub category: Category,
    shape: Shape,
    colours: [[f32; 3]; 3],
    tex: u64,
}

impl ObjectModel {
    /// Half extents `(along u, along v)` of a box around the footprint, centred on the origin.
    pub fn half_extents(&self) -> [f32; 2] {
        match self.shape {
            Shape::Apple { r, .. } => [r, r],
            Shape::Banana {
                phi, radius, r0, ..
            } => {
                let sag = radius * (1.0 - phi.cos());
                [radius * phi.sin() + r0, sag / 2.0 + r0]
            }
            Shape::Cup { r, handle_len, .. } => [r + handle_len, r],
            Shape::Knife { len, blade_w, .. } => [len / 2.0, blade_w / 2.0 + 1.0],
            Shape::Mouse { len, w, .. } => [len / 2.0, w / 2.0],
            Shape::Screwdriver { len, handle_r, .. } => [len / 2.0, handle_r],
            Shape::Toothbrush { len, handle_w, .. } => [len / 2.0, handle_w / 2.0 + 1.0],
            Shape::Toothpaste { len, w1, .. } => [len / 2.0, w1 / 2.0],
        }
    }

    /// The highest point of the top surface.
    pub fn max_height(&self) -> f32 {
        match self.shape {
            Shape::Apple { r, squash, .. } => 2.0 * r * squash + 9.0,
            Shape::Banana { r0, .. } => 1.7 * r0,
            Shape::Cup { h, .. } => h,
            Shape::Knife { handle_h, .. } => handle_h,
            Shape::Mouse { h, .. } => h + 1.0,
            Shape::Screwdriver { handle_r, .. } => 2.0 * handle_r,
            Shape::Toothbrush { .. } => 24.0,
            Shape::Toothpaste { h0, cap_r, .. } => (h0 + 1.0).max(2.0 * cap_r),
        }
    }
}
