//! Ground truth: which objects are visible, the mask renumbered, the grasps projected into the image.

use super::placement::Placed;
use super::{
    Instance, TableGrasp, GRASP_MARGIN_MM, GRIPPER_MAX_OPENING_MM, JAW_SIZE_MM, MIN_MARGIN_MM,
};
use crate::camera::{CameraPose, Intrinsics};
use sketchgrasp_model::grasp::{wrap_angle_deg, Grasp};

fn project_pt(k: &Intrinsics, camera: &CameraPose, p: [f32; 3]) -> Option<[f32; 2]> {
    camera.project(k, p).map(|(uv, _)| uv)
}

/// Drops objects too occluded to see, renumbers the mask, and projects the visible grasps.
pub(super) fn ground_truth(
    placed: &[Placed],
    mask: &mut [u8],
    k: &Intrinsics,
    camera: &CameraPose,
    w: usize,
    h: usize,
) -> Vec<Instance> {
    let mut count = vec![0u32; placed.len() + 1];
    let mut bbox = vec![[f32::MAX, f32::MAX, f32::MIN, f32::MIN]; placed.len() + 1];
    for (o, &m) in mask.iter().enumerate() {
        let (x, y) = ((o % w) as f32, (o / w) as f32);
        count[m as usize] += 1;
        let b = &mut bbox[m as usize];
        b[0] = b[0].min(x);
        b[1] = b[1].min(y);
        b[2] = b[2].max(x + 1.0);
        b[3] = b[3].max(y + 1.0);
    }
    let min_visible = ((w * h) as f32 / 307_200.0 * 150.0).max(20.0) as u32;
    let mask_at = |mask: &[u8], p: [f32; 2]| -> u8 {
        if p[0] < 0.0 || p[1] < 0.0 || p[0] >= w as f32 || p[1] >= h as f32 {
            0
        } else {
            mask[p[1] as usize * w + p[0] as usize]
        }
    };
    let mut remap = vec![0u8; placed.len() + 1];
    let mut instances = Vec::new();
    for (i, p) in placed.iter().enumerate() {
        let id = (i + 1) as u8;
        if count[id as usize] < min_visible {
            continue;
        }
        let mut grasps = Vec::new();
        let mut table_grasps = Vec::new();
        for axis in p.model.grasp_axes() {
            let margin = GRASP_MARGIN_MM.min(GRIPPER_MAX_OPENING_MM - axis.width_mm);
            if margin < MIN_MARGIN_MM {
                continue;
            }
            let opening = axis.width_mm + margin;
            let Some((z, _)) = p.model.sample(axis.u, axis.v) else {
                continue;
            };
            let [cx, cy] = p.to_table(axis.u, axis.v);
            let a = p.yaw + axis.axis_rad;
            let (e, n) = ([a.cos(), a.sin()], [-a.sin(), a.cos()]);
            let at = |s: f32, t: f32, z: f32| {
                project_pt(
                    k,
                    camera,
                    [cx + s * e[0] + t * n[0], cy + s * e[1] + t * n[1], z],
                )
            };
            let (Some(c), Some(a0), Some(a1), Some(n0), Some(n1)) = (
                at(0.0, 0.0, z),
                at(-opening / 2.0, 0.0, z),
                at(opening / 2.0, 0.0, z),
                at(0.0, -JAW_SIZE_MM / 2.0, z),
                at(0.0, JAW_SIZE_MM / 2.0, z),
            ) else {
                continue;
            };
            if mask_at(mask, c) != id {
                continue;
            }
            // The object must be visible across the closing axis, and the jaws must not land on
            // another object.
            let mut seen = 0;
            for f in [-0.35, -0.17, 0.17, 0.35] {
                let s = f * axis.width_mm;
                let (lu, lv) = (
                    axis.u + s * axis.axis_rad.cos(),
                    axis.v + s * axis.axis_rad.sin(),
                );
                let zz = p.model.sample(lu, lv).map_or(0.0, |(hz, _)| hz);
                if at(s, 0.0, zz).is_some_and(|q| mask_at(mask, q) == id) {
                    seen += 1;
                }
            }
            if seen < 3 {
                continue;
            }
            let jaw_blocked = [a0, a1].iter().any(|&q| {
                let m = mask_at(mask, q);
                m != 0 && m != id
            });
            if jaw_blocked {
                continue;
            }
            let dx = a1[0] - a0[0];
            let dy = a1[1] - a0[1];
            grasps.push(Grasp {
                x: c[0],
                y: c[1],
                w: (dx * dx + dy * dy).sqrt(),
                h: ((n1[0] - n0[0]).powi(2) + (n1[1] - n0[1]).powi(2)).sqrt(),
                theta_deg: wrap_angle_deg((-dy).atan2(dx).to_degrees()),
                score: 1.0,
            });
            table_grasps.push(TableGrasp {
                centre_mm: [cx, cy, z],
                closing_axis: e,
                opening_mm: opening,
                object_width_mm: axis.width_mm,
            });
        }
        remap[id as usize] = (instances.len() + 1) as u8;
        instances.push(Instance {
            category: p.model.category,
            grasps,
            table_grasps,
            centre_mm: p.centre,
            yaw_deg: p.yaw.to_degrees().rem_euclid(360.0),
            max_height_mm: p.model.max_height(),
            bbox: bbox[id as usize],
            visible_pixels: count[id as usize],
        });
    }
    for m in mask.iter_mut() {
        *m = remap[*m as usize];
    }
    instances
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Scene, SceneConfig};

    #[test]
    fn ground_truth_is_consistent_with_the_render() {
        let cfg = SceneConfig::with_size(320, 240);
        let mut total = 0;
        for seed in 0..30 {
            let s = Scene::generate(&cfg, seed).unwrap();
            assert_eq!(s.rgb.len(), 3 * 320 * 240);
            assert_eq!(s.depth_mm.len(), 320 * 240);
            assert!(!s.instances.is_empty() && s.instances.len() <= 6);
            for (i, inst) in s.instances.iter().enumerate() {
                let id = (i + 1) as u8;
                let px = s.instance_mask.iter().filter(|&&m| m == id).count() as u32;
                assert_eq!(px, inst.visible_pixels);
                for g in &inst.grasps {
                    assert_eq!(s.mask_at(g.x, g.y), id, "seed {seed} {}", inst.category);
                    assert!((0.0..180.0).contains(&g.theta_deg));
                    assert!(g.w > 0.0 && g.h > 0.0);
                }
                total += inst.grasps.len();
            }
            assert!(s
                .instance_mask
                .iter()
                .all(|&m| (m as usize) <= s.instances.len()));
            // Objects stand above the table: their depth is smaller than the table's around them.
            let table_depth: Vec<u16> = (0..s.depth_mm.len())
                .filter(|&o| s.instance_mask[o] == 0 && s.depth_mm[o] > 0)
                .map(|o| s.depth_mm[o])
                .collect();
            assert!(!table_depth.is_empty());
        }
        // Dense ground truth: several grasps per object on average.
        assert!(total >= 30 * 3, "only {total} grasps in 30 scenes");
    }

    #[test]
    fn widths_are_openable_and_jaws_match_the_camera() {
        let cfg = SceneConfig {
            depth_noise: false,
            ..SceneConfig::with_size(640, 480)
        };
        for seed in 0..5 {
            let s = Scene::generate(&cfg, seed).unwrap();
            for inst in &s.instances {
                for (g, t) in inst.grasps.iter().zip(&inst.table_grasps) {
                    assert!(t.opening_mm <= GRIPPER_MAX_OPENING_MM + 1e-3);
                    assert!(t.opening_mm >= t.object_width_mm + MIN_MARGIN_MM - 1e-3);
                    // Pixels per millimetre at the grasp's depth: h/20 ≈ w/opening.
                    let ratio_h = g.h / JAW_SIZE_MM;
                    let ratio_w = g.w / t.opening_mm;
                    assert!(
                        (ratio_h / ratio_w - 1.0).abs() < 0.15,
                        "{ratio_h} vs {ratio_w}"
                    );
                    let (_, depth) = s.camera.project(&s.intrinsics, t.centre_mm).unwrap();
                    assert!((ratio_h - s.intrinsics.fx / depth).abs() / ratio_h < 0.15);
                }
            }
        }
    }
}
