//! The per-pixel ray-cast render: the march through the height grid, shading, shadows, sensor depth.

use super::grid::{rasterise, Grid};
use super::placement::{place_objects, Placed};
use super::table::{scale, Table};
use super::truth::ground_truth;
use super::{Scene, SceneConfig, SceneError};
use crate::camera::{CameraPose, Intrinsics};
use crate::noise::{hash01, hash_gauss, mix64};
use rand::{Rng, SeedableRng};

impl Scene {
    /// Generates a scene; the same config and seed give the same bytes.
    pub fn generate(config: &SceneConfig, seed: u64) -> Result<Scene, SceneError> {
        config.validate()?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let k = Intrinsics::realsense_like(config.width, config.height);
        let [h0, h1] = config.camera_height_mm;
        let [t0, t1] = config.tilt_deg;
        let camera = CameraPose {
            height_mm: if h1 > h0 {
                rng.random_range(h0..h1)
            } else {
                h0
            },
            tilt_deg: if t1 > t0 {
                rng.random_range(t0..t1)
            } else {
                t0
            },
        };
        let table = Table::random(&mut rng);
        let tex_seed = rng.random::<u64>();

        let placed = place_objects(config, &k, &camera, &mut rng);
        let grid = rasterise(&placed, &k, &camera);

        let light = {
            let (lx, ly) = (
                rng.random_range(-0.6..0.6f32),
                rng.random_range(-0.6..0.6f32),
            );
            let len = (lx * lx + ly * ly + 1.0).sqrt();
            [lx / len, ly / len, 1.0 / len]
        };
        let ambient = rng.random_range(0.35..0.55f32);
        let exposure = rng.random_range(0.88..1.05f32) / (ambient + (1.0 - ambient) * light[2]);

        let (w, h) = (config.width as usize, config.height as usize);
        let mut rgb = vec![0u8; 3 * w * h];
        let mut depth = vec![0f32; w * h];
        let mut mask = vec![0u8; w * h];

        // Image-space boxes of each object's 3-D bounding box: pixels outside all of them see the
        // table directly.
        let boxes: Vec<[f32; 5]> = placed.iter().map(|p| image_box(p, &k, &camera)).collect();
        let centre = [0.0, 0.0, camera.height_mm];
        let rot = camera.r_table_from_camera();
        let shadow_boxes: Vec<[f32; 4]> = placed.iter().map(|p| shadow_box(p, light)).collect();
        let mut cands = Vec::with_capacity(placed.len());
        for py in 0..h {
            let v = py as f32 + 0.5;
            cands.clear();
            cands.extend(boxes.iter().filter(|b| v >= b[1] && v <= b[3]).copied());
            for px in 0..w {
                let u = px as f32 + 0.5;
                let dc = [(u - k.cx) / k.fx, (v - k.cy) / k.fy];
                let d = [
                    rot[0][0] * dc[0] + rot[0][1] * dc[1] + rot[0][2],
                    rot[1][0] * dc[0] + rot[1][1] * dc[1] + rot[1][2],
                    rot[2][0] * dc[0] + rot[2][1] * dc[1] + rot[2][2],
                ];
                let zmax = cands
                    .iter()
                    .filter(|b| u >= b[0] && u <= b[2])
                    .map(|b| b[4])
                    .fold(0.0f32, f32::max);
                let t_table = -camera.height_mm / d[2];
                let mut hit = None;
                if zmax > 0.0 {
                    let t_top = (zmax - camera.height_mm) / d[2];
                    let horiz = (t_table - t_top) * (d[0] * d[0] + d[1] * d[1]).sqrt();
                    let n = ((horiz / (0.7 * grid.cell)).ceil() as usize).max(1);
                    // March in grid units, incrementally.
                    let inv = 1.0 / grid.cell;
                    let dt = (t_table - t_top) / n as f32;
                    let mut gx = (centre[0] + t_top * d[0] - grid.x0) * inv;
                    let mut gy = (centre[1] + t_top * d[1] - grid.y0) * inv;
                    let mut z = centre[2] + t_top * d[2];
                    let (sx, sy, sz) = (dt * d[0] * inv, dt * d[1] * inv, dt * d[2]);
                    for step in 0..=n {
                        if gx >= 0.0 && gy >= 0.0 && gx < grid.nx as f32 && gy < grid.ny as f32 {
                            let idx = gy as usize * grid.nx + gx as usize;
                            if grid.inst[idx] > 0 && grid.height[idx] >= z {
                                // Through the top: where the ray crosses the cell's height; into
                                // a side wall: where it entered the cell (between two steps).
                                let t = t_top + step as f32 * dt;
                                let t_plane = (grid.height[idx] - camera.height_mm) / d[2];
                                hit = Some((idx, t_plane.clamp((t - dt).max(t_top), t)));
                                break;
                            }
                        }
                        gx += sx;
                        gy += sy;
                        z += sz;
                    }
                }
                let o = py * w + px;
                let colour = match hit {
                    Some((idx, t_hit)) => {
                        depth[o] = t_hit;
                        mask[o] = grid.inst[idx];
                        let n = grid.normal(idx);
                        let lambert =
                            (n[0] * light[0] + n[1] * light[1] + n[2] * light[2]).max(0.0);
                        let a = grid.albedo[idx];
                        scale(
                            [
                                a[0] as f32 / 255.0,
                                a[1] as f32 / 255.0,
                                a[2] as f32 / 255.0,
                            ],
                            exposure * (ambient + (1.0 - ambient) * lambert),
                        )
                    }
                    None => {
                        depth[o] = t_table;
                        let p = [t_table * d[0], t_table * d[1]];
                        let near = shadow_boxes
                            .iter()
                            .any(|b| p[0] >= b[0] && p[0] <= b[2] && p[1] >= b[1] && p[1] <= b[3]);
                        let shade = if near { shadow(&grid, p, light) } else { 1.0 };
                        scale(
                            table.albedo(tex_seed, p[0], p[1]),
                            exposure * (ambient + (1.0 - ambient) * light[2] * shade),
                        )
                    }
                };
                // Sensor noise: one hash gives each channel a triangular ±4 perturbation.
                let bits = mix64(tex_seed ^ (o as u64).wrapping_mul(0x9E37_79B9));
                for c in 0..3 {
                    let a =
                        ((bits >> (c * 16)) & 0xFF) as f32 + ((bits >> (c * 16 + 8)) & 0xFF) as f32;
                    let noise = (a - 255.0) / 64.0;
                    rgb[3 * o + c] = (colour[c] * 255.0 + noise).round().clamp(0.0, 255.0) as u8;
                }
            }
        }

        let depth_mm = sensor_depth(&depth, w, h, config.depth_noise, tex_seed);
        let instances = ground_truth(&placed, &mut mask, &k, &camera, w, h);
        Ok(Scene {
            width: config.width,
            height: config.height,
            rgb,
            depth_mm,
            instance_mask: mask,
            instances,
            intrinsics: k,
            camera,
            seed,
        })
    }
}

/// The table region an object can shadow: its footprint box stretched away from the light.
fn shadow_box(p: &Placed, light: [f32; 3]) -> [f32; 4] {
    let [eu, ev] = p.model.half_extents();
    let r = (eu * eu + ev * ev).sqrt();
    let reach = p.model.max_height() / light[2];
    let (sx, sy) = (-light[0] * reach, -light[1] * reach);
    [
        p.centre[0] - r + sx.min(0.0),
        p.centre[1] - r + sy.min(0.0),
        p.centre[0] + r + sx.max(0.0),
        p.centre[1] + r + sy.max(0.0),
    ]
}

/// Fraction of direct light reaching a table point (0.45 in an object's shadow).
fn shadow(grid: &Grid, p: [f32; 2], light: [f32; 3]) -> f32 {
    // March towards the light until above the tallest possible object.
    let (lx, ly) = (light[0] / light[2], light[1] / light[2]);
    let step = 2.0 * grid.cell;
    let horiz = (lx * lx + ly * ly).sqrt();
    if horiz < 1e-4 {
        return 1.0;
    }
    let max_h = 110.0;
    let n = (max_h * horiz / step).ceil() as usize;
    for s in 1..=n {
        let z = s as f32 * step / horiz;
        let q = [p[0] + lx * z, p[1] + ly * z];
        if let Some(idx) = grid.index(q[0], q[1]) {
            if grid.inst[idx] > 0 && grid.height[idx] >= z {
                return 0.45;
            }
        }
    }
    1.0
}

/// `[u0, v0, u1, v1, max_height]`: the image box of an object's 3-D bounding box.
fn image_box(p: &Placed, k: &Intrinsics, camera: &CameraPose) -> [f32; 5] {
    let [eu, ev] = p.model.half_extents();
    let hmax = p.model.max_height();
    let mut b = [f32::MAX, f32::MAX, f32::MIN, f32::MIN, hmax];
    for (su, sv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
        let [x, y] = p.to_table(su * eu, sv * ev);
        for z in [0.0, hmax] {
            if let Some((uv, _)) = camera.project(k, [x, y, z]) {
                b[0] = b[0].min(uv[0] - 1.0);
                b[1] = b[1].min(uv[1] - 1.0);
                b[2] = b[2].max(uv[0] + 1.0);
                b[3] = b[3].max(uv[1] + 1.0);
            }
        }
    }
    b
}

/// Quantised sensor depth: noise growing with distance, holes at depth edges, rare dropouts.
fn sensor_depth(depth: &[f32], w: usize, h: usize, noisy: bool, seed: u64) -> Vec<u16> {
    let mut out = vec![0u16; w * h];
    for y in 0..h {
        for x in 0..w {
            let o = y * w + x;
            let z = depth[o];
            if !noisy {
                out[o] = z.round().clamp(1.0, 65535.0) as u16;
                continue;
            }
            let edge = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|&(dx, dy)| {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    nx >= 0
                        && ny >= 0
                        && (nx as usize) < w
                        && (ny as usize) < h
                        && (depth[ny as usize * w + nx as usize] - z).abs() > 12.0
                });
            let r = hash01(seed ^ 0xDE97, x as i64, y as i64);
            if (edge && r < 0.5) || r > 0.999 {
                continue;
            }
            let sigma = 0.6 + 2.5e-6 * z * z;
            let noisy_z = z + sigma * hash_gauss(seed ^ 0xD, x as i64, y as i64);
            out[o] = noisy_z.round().clamp(1.0, 65535.0) as u16;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Category;

    #[test]
    fn same_seed_same_scene_and_seeds_differ() {
        let cfg = SceneConfig::with_size(160, 120);
        let a = Scene::generate(&cfg, 5).unwrap();
        let b = Scene::generate(&cfg, 5).unwrap();
        let c = Scene::generate(&cfg, 6).unwrap();
        assert_eq!(a, b);
        assert_ne!(a.rgb, c.rgb);
    }

    /// The tilted camera sees cup walls from the side: their depth must put the points on the
    /// wall, below the rim (a depth taken from the rim's height would float them in front of it).
    #[test]
    fn side_walls_get_their_own_depth() {
        let cfg = SceneConfig {
            depth_noise: false,
            ..SceneConfig::with_size(320, 240)
        };
        let (mut wall, mut cup_pixels, mut above) = (0usize, 0usize, 0usize);
        for seed in 0..40 {
            let s = Scene::generate(&cfg, seed).unwrap();
            for (n, inst) in s.instances.iter().enumerate() {
                let id = n as u8 + 1;
                for (o, &m) in s.instance_mask.iter().enumerate() {
                    if m != id || s.depth_mm[o] == 0 {
                        continue;
                    }
                    let (u, v) = ((o % 320) as f32 + 0.5, (o / 320) as f32 + 0.5);
                    let d = s.camera.ray(&s.intrinsics, u, v);
                    let z = s.camera.height_mm + s.depth_mm[o] as f32 * d[2];
                    above += (z > inst.max_height_mm + 1.5) as usize;
                    if inst.category == Category::Cup {
                        cup_pixels += 1;
                        wall += (z > 15.0 && z < inst.max_height_mm - 15.0) as usize;
                    }
                }
            }
        }
        assert_eq!(above, 0, "points above their object's top");
        assert!(cup_pixels > 2000, "{cup_pixels} cup pixels");
        // Side and inner walls are a good part of what the camera sees of a cup.
        assert!(
            wall * 10 > cup_pixels,
            "{wall} wall points of {cup_pixels} cup pixels"
        );
    }
}
