//! The height grid the objects are rasterised into (the higher surface wins).

use super::placement::Placed;
use crate::camera::{CameraPose, Intrinsics};

/// The height grid objects are rasterised into (table frame, square cells).
pub(super) struct Grid {
    pub(super) x0: f32,
    pub(super) y0: f32,
    pub(super) cell: f32,
    pub(super) nx: usize,
    pub(super) ny: usize,
    pub(super) height: Vec<f32>,
    pub(super) inst: Vec<u8>,
    pub(super) albedo: Vec<[u8; 3]>,
}

impl Grid {
    pub(super) fn index(&self, x: f32, y: f32) -> Option<usize> {
        let i = ((x - self.x0) / self.cell).floor();
        let j = ((y - self.y0) / self.cell).floor();
        if i < 0.0 || j < 0.0 || i >= self.nx as f32 || j >= self.ny as f32 {
            return None;
        }
        Some(j as usize * self.nx + i as usize)
    }
    pub(super) fn normal(&self, idx: usize) -> [f32; 3] {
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

pub(super) fn rasterise(placed: &[Placed], k: &Intrinsics, camera: &CameraPose) -> Grid {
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
