//! The pinhole camera of the synthetic world.
//!
//! Frames: the *table frame* has its origin on the table straight below the camera, z up, x to the
//! image's right, y towards the image's top. The *camera frame* is OpenCV's (x right, y down, z along
//! the optical axis). Untilted, the camera looks straight down; a tilt of τ turns the optical axis
//! towards +y about the camera's x axis. Pixels are continuous: pixel `(i, j)` covers
//! `[i, i+1) × [j, j+1)`, its centre is `(i + 0.5, j + 0.5)`, and `cx = width / 2`.

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    /// `[fx, fy, cx, cy]`.
    pub fn pinhole(&self) -> [f32; 4] {
        [self.fx, self.fy, self.cx, self.cy]
    }

    /// A RealSense-D435-like colour camera: fx = fy = 615 at 640 px wide, scaled with the width so
    /// the horizontal field of view (≈ 55°) is the same at every size; principal point at the centre.
    pub fn realsense_like(width: u32, height: u32) -> Self {
        let f = 615.0 * width as f32 / 640.0;
        Self {
            fx: f,
            fy: f,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
            width,
            height,
        }
    }
}

/// Where the camera sits above the table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraPose {
    /// Height of the optical centre above the table.
    pub height_mm: f32,
    /// Tilt of the optical axis away from straight down.
    pub tilt_deg: f32,
}

impl CameraPose {
    /// Rotation table ← camera: column k is camera axis k in table coordinates.
    pub fn r_table_from_camera(&self) -> [[f32; 3]; 3] {
        let (s, c) = self.tilt_deg.to_radians().sin_cos();
        // Rows of the matrix; columns are x_c = (1,0,0), y_c = (0,-c,-s), z_c = (0,s,-c).
        [[1.0, 0.0, 0.0], [0.0, -c, s], [0.0, -s, -c]]
    }

    /// The homogeneous transform table ← camera (millimetres).
    pub fn t_table_from_camera(&self) -> [[f32; 4]; 4] {
        let r = self.r_table_from_camera();
        [
            [r[0][0], r[0][1], r[0][2], 0.0],
            [r[1][0], r[1][1], r[1][2], 0.0],
            [r[2][0], r[2][1], r[2][2], self.height_mm],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// Direction in the table frame of the ray through image point `(u, v)`, scaled so that its
    /// camera-z component is 1: the point at parameter `t` has depth `t`.
    pub fn ray(&self, k: &Intrinsics, u: f32, v: f32) -> [f32; 3] {
        let dc = [(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0];
        mat_vec(&self.r_table_from_camera(), dc)
    }

    /// Projects a table-frame point: image point and depth (camera z), or `None` behind the camera.
    pub fn project(&self, k: &Intrinsics, p: [f32; 3]) -> Option<([f32; 2], f32)> {
        let r = self.r_table_from_camera();
        let d = [p[0], p[1], p[2] - self.height_mm];
        // Rᵀ·d: camera coordinates.
        let pc = [
            r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
            r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
            r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
        ];
        if pc[2] <= 1e-3 {
            return None;
        }
        Some((
            [k.fx * pc[0] / pc[2] + k.cx, k.fy * pc[1] / pc[2] + k.cy],
            pc[2],
        ))
    }

    /// Where the ray through `(u, v)` meets the horizontal plane at height `z_mm`, if in front.
    pub fn unproject_to_height(
        &self,
        k: &Intrinsics,
        u: f32,
        v: f32,
        z_mm: f32,
    ) -> Option<[f32; 3]> {
        let d = self.ray(k, u, v);
        if d[2] >= -1e-6 {
            return None;
        }
        let t = (z_mm - self.height_mm) / d[2];
        Some([t * d[0], t * d[1], z_mm])
    }
}

fn mat_vec(m: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_unproject() {
        let k = Intrinsics::realsense_like(640, 480);
        let cam = CameraPose {
            height_mm: 700.0,
            tilt_deg: 12.0,
        };
        for &(u, v, z) in &[
            (10.0, 20.0, 0.0),
            (320.0, 240.0, 50.0),
            (600.0, 470.0, 95.0),
        ] {
            let p = cam.unproject_to_height(&k, u, v, z).unwrap();
            let (uv, depth) = cam.project(&k, p).unwrap();
            assert!(
                (uv[0] - u).abs() < 1e-2 && (uv[1] - v).abs() < 1e-2,
                "{uv:?}"
            );
            // Depth of the ray parameter equals camera z.
            let d = cam.ray(&k, u, v);
            let t = (z - 700.0) / d[2];
            assert!((depth - t).abs() < 1e-2);
        }
    }

    #[test]
    fn untilted_camera_sees_the_point_below_at_the_centre() {
        let k = Intrinsics::realsense_like(640, 480);
        let cam = CameraPose {
            height_mm: 600.0,
            tilt_deg: 0.0,
        };
        let (uv, depth) = cam.project(&k, [0.0, 0.0, 0.0]).unwrap();
        assert!((uv[0] - 320.0).abs() < 1e-4 && (uv[1] - 240.0).abs() < 1e-4);
        assert!((depth - 600.0).abs() < 1e-3);
        // +y on the table is up in the image; +x is right.
        let (uv, _) = cam.project(&k, [0.0, 100.0, 0.0]).unwrap();
        assert!(uv[1] < 240.0);
        let (uv, _) = cam.project(&k, [100.0, 0.0, 0.0]).unwrap();
        assert!(uv[0] > 320.0);
        // A tilt looks further towards +y: the point below moves down the image.
        let tilted = CameraPose {
            height_mm: 600.0,
            tilt_deg: 10.0,
        };
        let (uv, _) = tilted.project(&k, [0.0, 0.0, 0.0]).unwrap();
        assert!(uv[1] > 240.0);
    }
}
