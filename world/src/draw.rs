//! Drawing ground truth over an image, for `world show` and debugging.

use crate::vmrd::VmrdDataset;
use crate::LoadError;
use image::{Rgb, RgbImage};
use sketchgrasp_model::grasp::Grasp;

/// Draws a line with Bresenham's algorithm, clipped to the image.
pub fn line(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], colour: [u8; 3]) {
    let (mut x0, mut y0) = (a[0].floor() as i64, a[1].floor() as i64);
    let (x1, y1) = (b[0].floor() as i64, b[1].floor() as i64);
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let mut err = dx + dy;
    // Bounded: a line never needs more steps than its longer side.
    for _ in 0..=(dx.max(-dy) + 1).min(1 << 16) {
        if x0 >= 0 && y0 >= 0 && (x0 as u32) < img.width() && (y0 as u32) < img.height() {
            img.put_pixel(x0 as u32, y0 as u32, Rgb(colour));
        }
        if x0 == x1 && y0 == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x0 += sx;
        }
        if e2 <= dx {
            err += dx;
            y0 += sy;
        }
    }
}

/// Draws a grasp rectangle the usual way: jaws (the `h` edges) in red, opening edges in blue.
pub fn grasp(img: &mut RgbImage, g: &Grasp) {
    let c = g.corners();
    line(img, c[0], c[1], [40, 90, 255]);
    line(img, c[2], c[3], [40, 90, 255]);
    line(img, c[1], c[2], [255, 30, 30]);
    line(img, c[3], c[0], [255, 30, 30]);
}

/// An RGB8 buffer as an image (`None` if the length does not match).
pub fn to_image(rgb: &[u8], width: u32, height: u32) -> Option<RgbImage> {
    RgbImage::from_raw(width, height, rgb.to_vec())
}

/// A dataset image with its ground-truth grasps drawn over it.
pub fn dataset_overlay(ds: &VmrdDataset, id: &str) -> Result<RgbImage, LoadError> {
    let path = ds.image_path(id);
    let mut img = image::open(&path)
        .map_err(|e| LoadError::Invalid {
            file: path.display().to_string(),
            message: format!("cannot read image: {e}"),
        })?
        .to_rgb8();
    for (_, grasps) in ds.ground_truth(id)? {
        for g in &grasps {
            grasp(&mut img, g);
        }
    }
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_hit_their_end_points_and_clip() {
        let mut img = RgbImage::new(10, 10);
        line(&mut img, [1.0, 1.0], [8.0, 5.0], [255, 0, 0]);
        assert_eq!(img.get_pixel(1, 1).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(8, 5).0, [255, 0, 0]);
        let lit = img.pixels().filter(|p| p.0[0] == 255).count();
        assert_eq!(lit, 8); // max(|dx|, |dy|) + 1
        line(&mut img, [-50.0, -50.0], [50.0, 50.0], [0, 255, 0]);
        assert_eq!(img.get_pixel(9, 9).0, [0, 255, 0]);
    }
}
