//! The grasp axes a person would annotate on each object.

use super::footprint::{
    banana_radius, mouse_half_width, toothbrush_half_width, toothpaste_half_width,
};
use super::{LocalGrasp, ObjectModel, Shape};

impl ObjectModel {
    /// The grasp axes a human annotator would mark: across the narrow axis at several places along
    /// the body, on handles. Widths are the object's; the gripper margin is added by the caller.
    pub fn grasp_axes(&self) -> Vec<LocalGrasp> {
        use std::f32::consts::FRAC_PI_2;
        let across = |u: f32, width: f32| LocalGrasp {
            u,
            v: 0.0,
            axis_rad: FRAC_PI_2,
            width_mm: width,
        };
        match self.shape {
            Shape::Apple { r, .. } => (0..6)
                .map(|k| LocalGrasp {
                    u: 0.0,
                    v: 0.0,
                    axis_rad: k as f32 * std::f32::consts::PI / 6.0,
                    width_mm: 2.0 * r,
                })
                .collect(),
            Shape::Banana {
                phi,
                radius,
                r0,
                cy,
            } => (-3..=3)
                .map(|k| {
                    let t = k as f32 * 0.2;
                    let a = t * phi;
                    let (dir_u, dir_v) = (a.sin(), -a.cos());
                    LocalGrasp {
                        u: radius * dir_u,
                        v: cy + radius * dir_v,
                        axis_rad: dir_v.atan2(dir_u),
                        width_mm: 2.0 * banana_radius(r0, t).0,
                    }
                })
                .collect(),
            Shape::Cup {
                r,
                wall,
                handle_len,
                handle_w,
                ..
            } => {
                let mut g = vec![
                    across(r + 0.4 * handle_len, handle_w),
                    across(r + 0.7 * handle_len, handle_w),
                ];
                for k in 0..6 {
                    let a = (30.0 + 60.0 * k as f32).to_radians();
                    let rr = r - wall / 2.0;
                    g.push(LocalGrasp {
                        u: rr * a.cos(),
                        v: rr * a.sin(),
                        axis_rad: a,
                        width_mm: wall,
                    });
                }
                for a in [60.0f32, 90.0, 120.0] {
                    g.push(LocalGrasp {
                        u: 0.0,
                        v: 0.0,
                        axis_rad: a.to_radians(),
                        width_mm: 2.0 * r,
                    });
                }
                g
            }
            Shape::Knife {
                len,
                handle_len,
                handle_w,
                ..
            } => [0.2, 0.4, 0.6, 0.8]
                .iter()
                .map(|f| across(-len / 2.0 + f * handle_len, handle_w))
                .collect(),
            Shape::Mouse { len, w, .. } => [-0.3, -0.15, 0.0, 0.15, 0.3]
                .iter()
                .map(|f| {
                    let u = f * len;
                    across(u, 2.0 * mouse_half_width(len, w, u))
                })
                .collect(),
            Shape::Screwdriver {
                len,
                handle_len,
                handle_r,
                shaft_r,
                ..
            } => {
                let u0 = -len / 2.0;
                let shaft = len - handle_len;
                let mut g: Vec<LocalGrasp> = [0.3, 0.5, 0.7]
                    .iter()
                    .map(|f| across(u0 + f * handle_len, 2.0 * handle_r))
                    .collect();
                for f in [0.35, 0.65] {
                    g.push(across(u0 + handle_len + f * shaft, 2.0 * shaft_r));
                }
                g
            }
            Shape::Toothbrush {
                len,
                handle_w,
                head_len,
                ..
            } => {
                let (a, b) = (-len / 2.0 + 15.0, len / 2.0 - head_len - 35.0);
                (0..5)
                    .map(|k| {
                        let u = a + (b - a) * k as f32 / 4.0;
                        across(u, 2.0 * toothbrush_half_width(len, handle_w, head_len, u))
                    })
                    .collect()
            }
            Shape::Toothpaste {
                len,
                cap_len,
                cap_r,
                w0,
                w1,
                ..
            } => {
                let shoulder = len / 2.0 - cap_len - 8.0;
                let body = shoulder + len / 2.0;
                let mut g: Vec<LocalGrasp> = [0.15, 0.35, 0.55, 0.75]
                    .iter()
                    .map(|&s| across(shoulder - s * body, 2.0 * toothpaste_half_width(w0, w1, s)))
                    .collect();
                g.push(across(len / 2.0 - cap_len / 2.0, 2.0 * cap_r));
                g
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Category;
    use rand::SeedableRng;

    #[test]
    fn every_grasp_axis_opens_within_the_gripper_with_its_margin() {
        // An axis too wide for the gripper gets no grasp; then two objects that look alike can
        // differ in their annotation by a pixel (the cup's body did, until its size was bounded).
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for _ in 0..200 {
            for c in Category::ALL {
                for g in ObjectModel::random(c, &mut rng).grasp_axes() {
                    assert!(
                        g.width_mm + crate::scene::MIN_MARGIN_MM
                            <= crate::scene::GRIPPER_MAX_OPENING_MM,
                        "{c}: a {} mm axis",
                        g.width_mm
                    );
                }
            }
        }
    }

    #[test]
    fn every_grasp_axis_centre_lies_on_its_object() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            for c in Category::ALL {
                let m = ObjectModel::random(c, &mut rng);
                let axes = m.grasp_axes();
                assert!(axes.len() >= 4, "{c}: {} axes", axes.len());
                for g in axes {
                    assert!(
                        m.sample(g.u, g.v).is_some(),
                        "{c} axis at ({}, {})",
                        g.u,
                        g.v
                    );
                    assert!(g.width_mm > 2.0 && g.width_mm < 100.0);
                }
            }
        }
    }
}
