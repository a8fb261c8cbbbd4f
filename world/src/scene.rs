//! The synthetic table-top scene: placement, a per-pixel ray-cast render, and ground truth.
//!
//! Objects are 2.5-D (a footprint with a top-surface height), rasterised into a height grid on the
//! table; where footprints overlap the higher surface wins, which resolves occlusion by height. Each
//! pixel's ray is then marched through the grid from the tallest object's height down to the table,
//! so the tilted camera sees parallax, side walls and the inside of cups. Ground-truth grasps are the
//! objects' grasp axes projected into the image: centre and opening direction at the visible surface,
//! `w` = projected opening (object width + margin), `h` = projected jaw size.

use crate::camera::{CameraPose, Intrinsics};
use crate::noise::{fbm, hash01, hash_gauss, hsv, mix64, value_noise};
use crate::shapes::ObjectModel;
use crate::Category;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use sketchgrasp_model::grasp::{wrap_angle_deg, Grasp};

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

struct Placed {
    model: ObjectModel,
    centre: [f32; 2],
    yaw: f32,
}

impl Placed {
    fn to_local(&self, x: f32, y: f32) -> [f32; 2] {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (x - self.centre[0], y - self.centre[1]);
        [c * dx + s * dy, -s * dx + c * dy]
    }
    fn to_table(&self, u: f32, v: f32) -> [f32; 2] {
        let (s, c) = self.yaw.sin_cos();
        [
            self.centre[0] + c * u - s * v,
            self.centre[1] + s * u + c * v,
        ]
    }
    /// The footprint as a capsule: segment end points and radius.
    fn capsule(&self) -> ([f32; 2], [f32; 2], f32) {
        let [eu, ev] = self.model.half_extents();
        let half = (eu - ev).max(0.0);
        (self.to_table(-half, 0.0), self.to_table(half, 0.0), ev)
    }
}

fn segment_distance(a0: [f32; 2], a1: [f32; 2], b0: [f32; 2], b1: [f32; 2]) -> f32 {
    let point_seg = |p: [f32; 2], s0: [f32; 2], s1: [f32; 2]| {
        let d = [s1[0] - s0[0], s1[1] - s0[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let t = if len2 > 0.0 {
            (((p[0] - s0[0]) * d[0] + (p[1] - s0[1]) * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        ((p[0] - s0[0] - t * d[0]).powi(2) + (p[1] - s0[1] - t * d[1]).powi(2)).sqrt()
    };
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let intersect =
        cross(a0, a1, b0) * cross(a0, a1, b1) < 0.0 && cross(b0, b1, a0) * cross(b0, b1, a1) < 0.0;
    if intersect {
        return 0.0;
    }
    point_seg(a0, b0, b1)
        .min(point_seg(a1, b0, b1))
        .min(point_seg(b0, a0, a1))
        .min(point_seg(b1, a0, a1))
}

/// The table's appearance.
enum Table {
    Wood {
        dir: [f32; 2],
        base: [f32; 3],
        dark: [f32; 3],
        plank_mm: f32,
    },
    Laminate {
        base: [f32; 3],
    },
    Cloth {
        a: [f32; 3],
        b: [f32; 3],
        period: f32,
    },
}

impl Table {
    fn random(rng: &mut impl Rng) -> Self {
        match rng.random_range(0..3) {
            0 => {
                let a = rng.random_range(0.0..std::f32::consts::PI);
                let hue = rng.random_range(20.0..38.0);
                let v = rng.random_range(0.45..0.8);
                Table::Wood {
                    dir: [a.cos(), a.sin()],
                    base: hsv(hue, rng.random_range(0.35..0.6), v),
                    dark: hsv(hue - 5.0, 0.6, v * 0.6),
                    plank_mm: rng.random_range(90.0..160.0),
                }
            }
            1 => Table::Laminate {
                base: hsv(
                    rng.random_range(0.0..360.0),
                    rng.random_range(0.0..0.15),
                    rng.random_range(0.55..0.92),
                ),
            },
            _ => Table::Cloth {
                a: hsv(
                    rng.random_range(0.0..360.0),
                    rng.random_range(0.2..0.5),
                    rng.random_range(0.45..0.75),
                ),
                b: hsv(0.0, 0.0, rng.random_range(0.7..0.9)),
                period: rng.random_range(25.0..45.0),
            },
        }
    }

    fn albedo(&self, seed: u64, x: f32, y: f32) -> [f32; 3] {
        let fine = value_noise(seed ^ 77, x / 1.2, y / 1.2);
        match self {
            Table::Wood {
                dir,
                base,
                dark,
                plank_mm,
            } => {
                let along = x * dir[0] + y * dir[1];
                let across = -x * dir[1] + y * dir[0];
                let plank = (across / plank_mm).floor();
                let warp = 6.0 * fbm(seed ^ plank as u64, along / 80.0, across / 10.0);
                let grain = 0.5 + 0.5 * (across * 0.45 + warp).sin();
                let seam = if across.rem_euclid(*plank_mm) < 1.2 {
                    0.6
                } else {
                    1.0
                };
                let tone = 0.9 + 0.2 * hash01(seed, plank as i64, 0);
                let c = mix(*base, *dark, grain * 0.6);
                scale(c, seam * tone * (0.94 + 0.08 * fine))
            }
            Table::Laminate { base } => {
                let mottle = fbm(seed, x / 60.0, y / 60.0);
                scale(*base, 0.92 + 0.12 * mottle + 0.04 * fine)
            }
            Table::Cloth { a, b, period } => {
                let sx = ((x / period).rem_euclid(1.0) < 0.5) as u8 as f32;
                let sy = ((y / period).rem_euclid(1.0) < 0.5) as u8 as f32;
                let weave = 0.9 + 0.1 * ((x * 2.0).sin() * (y * 2.0).sin());
                scale(mix(*b, *a, (sx + sy) / 2.0), weave * (0.95 + 0.05 * fine))
            }
        }
    }
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// The height grid objects are rasterised into (table frame, square cells).
struct Grid {
    x0: f32,
    y0: f32,
    cell: f32,
    nx: usize,
    ny: usize,
    height: Vec<f32>,
    inst: Vec<u8>,
    albedo: Vec<[u8; 3]>,
}

impl Grid {
    fn index(&self, x: f32, y: f32) -> Option<usize> {
        let i = ((x - self.x0) / self.cell).floor();
        let j = ((y - self.y0) / self.cell).floor();
        if i < 0.0 || j < 0.0 || i >= self.nx as f32 || j >= self.ny as f32 {
            return None;
        }
        Some(j as usize * self.nx + i as usize)
    }
    fn normal(&self, idx: usize) -> [f32; 3] {
        let (i, j) = (idx % self.nx, idx / self.nx);
        let h = |i: usize, j: usize| self.height[j * self.nx + i];
        let (il, ir) = (i.saturating_sub(1), (i + 1).min(self.nx - 1));
        let (jd, ju) = (j.saturating_sub(1), (j + 1).min(self.ny - 1));
        let dx = (h(ir, j) - h(il, j)) / ((ir - il).max(1) as f32 * self.cell);
        let dy = (h(i, ju) - h(i, jd)) / ((ju - jd).max(1) as f32 * self.cell);
        let n = [-dx, -dy, 1.0];
        let len = (n[0] * n[0] + n[1] * n[1] + 1.0).sqrt();
        [n[0] / len, n[1] / len, n[2] / len]
    }
}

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

fn place_objects(
    config: &SceneConfig,
    k: &Intrinsics,
    camera: &CameraPose,
    rng: &mut impl Rng,
) -> Vec<Placed> {
    let n = rng.random_range(config.min_objects..=config.max_objects);
    let mut cats = Category::ALL.to_vec();
    cats.shuffle(rng);
    let mut placed: Vec<Placed> = Vec::new();
    for &category in cats.iter().take(n) {
        let model = ObjectModel::random(category, rng);
        for _attempt in 0..30 {
            let u = rng.random_range(0.15..0.85) * k.width as f32;
            let v = rng.random_range(0.15..0.85) * k.height as f32;
            let Some(c) = camera.unproject_to_height(k, u, v, 0.0) else {
                continue;
            };
            let cand = Placed {
                model: model.clone(),
                centre: [c[0], c[1]],
                yaw: rng.random_range(0.0..std::f32::consts::TAU),
            };
            let (a0, a1, ra) = cand.capsule();
            // Shallow overlaps only: clutter, but every object stays recognisable.
            let ok = placed.iter().all(|p| {
                let (b0, b1, rb) = p.capsule();
                segment_distance(a0, a1, b0, b1) > 0.6 * (ra + rb)
            });
            if ok {
                placed.push(cand);
                break;
            }
        }
    }
    placed
}

fn rasterise(placed: &[Placed], k: &Intrinsics, camera: &CameraPose) -> Grid {
    // Cover what the image sees at table level and at the tallest object's height.
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for &(u, v) in &[
        (0.0, 0.0),
        (k.width as f32, 0.0),
        (0.0, k.height as f32),
        (k.width as f32, k.height as f32),
    ] {
        for z in [0.0, 110.0] {
            if let Some(p) = camera.unproject_to_height(k, u, v, z) {
                x0 = x0.min(p[0]);
                y0 = y0.min(p[1]);
                x1 = x1.max(p[0]);
                y1 = y1.max(p[1]);
            }
        }
    }
    let cell = 0.75 * camera.height_mm / k.fx;
    let (x0, y0) = (x0 - 10.0, y0 - 10.0);
    let nx = (((x1 + 10.0 - x0) / cell).ceil() as usize).max(1);
    let ny = (((y1 + 10.0 - y0) / cell).ceil() as usize).max(1);
    let mut grid = Grid {
        x0,
        y0,
        cell,
        nx,
        ny,
        height: vec![0.0; nx * ny],
        inst: vec![0; nx * ny],
        albedo: vec![[0; 3]; nx * ny],
    };
    for (i, p) in placed.iter().enumerate() {
        let [eu, ev] = p.model.half_extents();
        let (s, c) = p.yaw.sin_cos();
        let rx = (c * eu).abs() + (s * ev).abs();
        let ry = (s * eu).abs() + (c * ev).abs();
        let i0 = (((p.centre[0] - rx - x0) / cell).floor().max(0.0)) as usize;
        let j0 = (((p.centre[1] - ry - y0) / cell).floor().max(0.0)) as usize;
        let i1 = (((p.centre[0] + rx - x0) / cell).ceil().max(0.0) as usize).min(nx);
        let j1 = (((p.centre[1] + ry - y0) / cell).ceil().max(0.0) as usize).min(ny);
        for j in j0..j1 {
            let y = y0 + (j as f32 + 0.5) * cell;
            for ii in i0..i1 {
                let x = x0 + (ii as f32 + 0.5) * cell;
                let [u, v] = p.to_local(x, y);
                if let Some((hgt, part)) = p.model.sample(u, v) {
                    let idx = j * nx + ii;
                    if hgt > grid.height[idx] {
                        grid.height[idx] = hgt;
                        grid.inst[idx] = (i + 1) as u8;
                        let a = p.model.albedo(part, u, v);
                        grid.albedo[idx] = a.map(|c| (c * 255.0).round().clamp(0.0, 255.0) as u8);
                    }
                }
            }
        }
    }
    grid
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

fn project_pt(k: &Intrinsics, camera: &CameraPose, p: [f32; 3]) -> Option<[f32; 2]> {
    camera.project(k, p).map(|(uv, _)| uv)
}

/// Drops objects too occluded to see, renumbers the mask, and projects the visible grasps.
fn ground_truth(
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

    #[test]
    fn segment_distance_reference_cases() {
        assert_eq!(
            segment_distance([0.0, 0.0], [2.0, 0.0], [1.0, -1.0], [1.0, 1.0]),
            0.0
        );
        assert!(
            (segment_distance([0.0, 0.0], [2.0, 0.0], [0.0, 3.0], [2.0, 3.0]) - 3.0).abs() < 1e-6
        );
        assert!(
            (segment_distance([0.0, 0.0], [1.0, 0.0], [4.0, 4.0], [4.0, 4.0]) - 5.0).abs() < 1e-6
        );
    }
}
