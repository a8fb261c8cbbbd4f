//! Grasp rectangles drawn into an RGB8 buffer, for `/api/frame.jpg`.

use sketchgrasp_ipc_types::GraspRect;

/// The four corners in image pixels, in order around the rectangle: the model's own rule.
pub fn corners(g: &GraspRect) -> [[f32; 2]; 4] {
    sketchgrasp_model::grasp::Grasp::from(*g).corners()
}

/// Outlines `g` in `color`, `thickness` pixels wide; parts outside the image are clipped.
pub fn grasp(
    rgb: &mut [u8],
    width: u32,
    height: u32,
    g: &GraspRect,
    color: [u8; 3],
    thickness: u32,
) {
    let c = corners(g);
    if c.iter().flatten().any(|v| !v.is_finite()) {
        return;
    }
    for i in 0..4 {
        line(rgb, width, height, c[i], c[(i + 1) % 4], color, thickness);
    }
}

fn line(
    rgb: &mut [u8],
    width: u32,
    height: u32,
    a: [f32; 2],
    b: [f32; 2],
    color: [u8; 3],
    thickness: u32,
) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    // A bad grasp could be huge; no line is drawn longer than a few image diagonals.
    let steps = dx
        .abs()
        .max(dy.abs())
        .ceil()
        .min(4.0 * (width + height) as f32) as usize;
    let r = thickness as i64 / 2;
    for s in 0..=steps {
        let t = if steps == 0 {
            0.0
        } else {
            s as f32 / steps as f32
        };
        let (x, y) = (
            (a[0] + t * dx).round() as i64,
            (a[1] + t * dy).round() as i64,
        );
        for oy in -r..=(thickness as i64 - 1 - r) {
            for ox in -r..=(thickness as i64 - 1 - r) {
                let (px, py) = (x + ox, y + oy);
                if px >= 0 && py >= 0 && px < width as i64 && py < height as i64 {
                    let i = (py as usize * width as usize + px as usize) * 3;
                    if let Some(p) = rgb.get_mut(i..i + 3) {
                        p.copy_from_slice(&color);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_axis_aligned_rectangle_is_outlined_and_clipped() {
        let (w, h) = (20u32, 10u32);
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        let g = GraspRect {
            x: 10.0,
            y: 5.0,
            w: 8.0,
            h: 4.0,
            theta_deg: 0.0,
            score: 1.0,
        };
        grasp(&mut rgb, w, h, &g, [255, 0, 0], 1);
        let px = |x: u32, y: u32| rgb[((y * w + x) * 3) as usize];
        assert_eq!(px(6, 3), 255, "a corner");
        assert_eq!(px(14, 7), 255, "the opposite corner");
        assert_eq!(px(10, 5), 0, "the centre stays");
        // Far outside and non-finite rectangles draw nothing and do not panic.
        let far = GraspRect { x: -1e9, ..g };
        grasp(&mut rgb, w, h, &far, [0, 255, 0], 3);
        let nan = GraspRect { x: f32::NAN, ..g };
        grasp(&mut rgb, w, h, &nan, [0, 255, 0], 3);
        assert!(rgb.chunks(3).all(|p| p[1] == 0));
    }
}
