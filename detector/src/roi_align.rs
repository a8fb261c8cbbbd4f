//! ROI Align, torchvision's `roi_align(..., aligned=True)` on an NHWC map.
//!
//! Sampling and alignment, exactly as torchvision does it (and as the candle training side must):
//! - A box in input pixels is scaled by `1/stride` and shifted by −0.5, so that feature cell `i`
//!   covers `[i, i+1)` in scaled units and its value sits at its centre `i + 0.5` (`aligned=True`).
//!   No minimum ROI size is imposed.
//! - The ROI is cut into `P × P` bins; each bin takes `g × g` samples (`g = sampling_ratio`) at the
//!   centres of a regular `g × g` sub-grid, and averages them (divide by `g²`).
//! - A sample is bilinearly interpolated from its four neighbours. A sample with `y < −1`, `y > H`,
//!   `x < −1` or `x > W` contributes 0 (but still counts in `g²`); otherwise coordinates are clamped
//!   into `[0, H−1] × [0, W−1]` first, so just outside the border reads the border cells.
//!
//! The output of ROI `r` is `P × P × C`, NHWC like its input.

use crate::boxes::BoxXyxy;
use faer::Par;

/// Scale from input pixels to feature cells (1/stride), output side P, samples per bin edge g.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoiAlignParams {
    pub spatial_scale: f32,
    pub pool: usize,
    pub sampling_ratio: usize,
}

impl RoiAlignParams {
    pub fn new(spatial_scale: f32, pool: usize, sampling_ratio: usize) -> Self {
        Self {
            spatial_scale,
            pool,
            sampling_ratio,
        }
    }
}

/// One bilinear sample's four taps along an axis: `(low, high, weight_low, weight_high)`, or `None`
/// when the sample is outside the map.
fn axis_taps(v: f32, size: usize) -> Option<(usize, usize, f32, f32)> {
    let size_f = size as f32;
    if v < -1.0 || v > size_f {
        return None;
    }
    let v = v.max(0.0);
    let low = v as usize; // v ≥ 0: truncation is floor
    if low >= size - 1 {
        return Some((size - 1, size - 1, 1.0, 0.0));
    }
    let l = v - low as f32;
    Some((low, low + 1, 1.0 - l, l))
}

/// The sample positions along one axis for bin `p`: start + p·bin + (i + 0.5)·bin/g.
fn sample_coord(start: f32, bin: f32, p: usize, i: usize, g: usize) -> f32 {
    start + p as f32 * bin + (i as f32 + 0.5) * bin / g as f32
}

/// ROI Align of every box over an `h × w × c` map; returns `boxes.len() × P × P × C`.
///
/// Fast path: per bin the `4·g²` (pixel, weight) taps are gathered first (the weight is separable in
/// y and x), then accumulated over all channels at once, which is contiguous in NHWC, in the CPU's
/// widest vectors.
pub fn roi_align(
    map: &[f32],
    h: usize,
    w: usize,
    c: usize,
    boxes: &[BoxXyxy],
    params: RoiAlignParams,
    par: Par,
) -> Vec<f32> {
    debug_assert_eq!(map.len(), h * w * c);
    let pool = params.pool;
    let per_box = pool * pool * c;
    let mut out = vec![0.0f32; boxes.len() * per_box];
    if h == 0 || w == 0 || boxes.is_empty() {
        return out;
    }
    // Boxes split evenly across the threads; each box's bins are its own.
    let chunk = boxes.len().div_ceil(par.degree().max(1));
    let jobs: Vec<(&[BoxXyxy], &mut [f32])> = boxes
        .chunks(chunk)
        .zip(out.chunks_mut(chunk * per_box))
        .collect();
    let run = |(b, o): (&[BoxXyxy], &mut [f32])| {
        sketchgrasp_model::vectorised!(align_all(map, h, w, c, b, params, o))
    };
    if jobs.len() == 1 {
        jobs.into_iter().for_each(run);
    } else {
        use rayon::prelude::*;
        jobs.into_par_iter().for_each(run);
    }
    out
}

/// The fast path's loops, compiled inside each [`sketchgrasp_model::vectorised!`] variant: the
/// channel loop is where the time goes.
#[inline(always)]
fn align_all(
    map: &[f32],
    h: usize,
    w: usize,
    c: usize,
    boxes: &[BoxXyxy],
    params: RoiAlignParams,
    out: &mut [f32],
) {
    let RoiAlignParams {
        spatial_scale,
        pool,
        sampling_ratio: g,
    } = params;
    let inv_count = 1.0 / (g * g).max(1) as f32;
    let mut ytaps = Vec::with_capacity(g);
    let mut xtaps = Vec::with_capacity(g);
    for (r, b) in boxes.iter().enumerate() {
        let (x0, y0) = (b.x1 * spatial_scale - 0.5, b.y1 * spatial_scale - 0.5);
        let bw = (b.x2 * spatial_scale - 0.5 - x0) / pool as f32;
        let bh = (b.y2 * spatial_scale - 0.5 - y0) / pool as f32;
        for py in 0..pool {
            ytaps.clear();
            ytaps.extend((0..g).filter_map(|i| axis_taps(sample_coord(y0, bh, py, i, g), h)));
            for px in 0..pool {
                xtaps.clear();
                xtaps.extend((0..g).filter_map(|i| axis_taps(sample_coord(x0, bw, px, i, g), w)));
                let o = ((r * pool + py) * pool + px) * c;
                let dst = &mut out[o..o + c];
                for &(yl, yh, wyl, wyh) in &ytaps {
                    for &(xl, xh, wxl, wxh) in &xtaps {
                        for (yy, wy) in [(yl, wyl), (yh, wyh)] {
                            for (xx, wx) in [(xl, wxl), (xh, wxh)] {
                                let wgt = wy * wx * inv_count;
                                if wgt == 0.0 {
                                    continue;
                                }
                                let s = (yy * w + xx) * c;
                                for (d, &v) in dst.iter_mut().zip(&map[s..s + c]) {
                                    *d += wgt * v;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// torchvision's bilinear interpolation, transcribed literally (one channel at a time).
fn bilinear_reference(map: &[f32], h: usize, w: usize, c: usize, ch: usize, y: f32, x: f32) -> f64 {
    if y < -1.0 || y > h as f32 || x < -1.0 || x > w as f32 {
        return 0.0;
    }
    let mut y = if y <= 0.0 { 0.0 } else { y };
    let mut x = if x <= 0.0 { 0.0 } else { x };
    let mut y_low = y as usize;
    let mut x_low = x as usize;
    let y_high;
    let x_high;
    if y_low >= h - 1 {
        y_low = h - 1;
        y_high = h - 1;
        y = y_low as f32;
    } else {
        y_high = y_low + 1;
    }
    if x_low >= w - 1 {
        x_low = w - 1;
        x_high = w - 1;
        x = x_low as f32;
    } else {
        x_high = x_low + 1;
    }
    let (ly, lx) = ((y - y_low as f32) as f64, (x - x_low as f32) as f64);
    let (hy, hx) = (1.0 - ly, 1.0 - lx);
    let at = |yy: usize, xx: usize| map[(yy * w + xx) * c + ch] as f64;
    hy * hx * at(y_low, x_low)
        + hy * lx * at(y_low, x_high)
        + ly * hx * at(y_high, x_low)
        + ly * lx * at(y_high, x_high)
}

/// The naive reference for [`roi_align`]: torchvision's CPU kernel loop by loop. Deliberately
/// independent of the fast path (its own sampling and interpolation): the tests compare the two.
pub fn roi_align_reference(
    map: &[f32],
    h: usize,
    w: usize,
    c: usize,
    boxes: &[BoxXyxy],
    params: RoiAlignParams,
) -> Vec<f32> {
    let RoiAlignParams {
        spatial_scale,
        pool,
        sampling_ratio: g,
    } = params;
    let mut out = vec![0.0f32; boxes.len() * pool * pool * c];
    for (r, b) in boxes.iter().enumerate() {
        let start_w = b.x1 * spatial_scale - 0.5;
        let start_h = b.y1 * spatial_scale - 0.5;
        let roi_w = b.x2 * spatial_scale - 0.5 - start_w;
        let roi_h = b.y2 * spatial_scale - 0.5 - start_h;
        let bin_h = roi_h / pool as f32;
        let bin_w = roi_w / pool as f32;
        for ch in 0..c {
            for ph in 0..pool {
                for pw in 0..pool {
                    let mut sum = 0.0f64;
                    for iy in 0..g {
                        let y = start_h + ph as f32 * bin_h + (iy as f32 + 0.5) * bin_h / g as f32;
                        for ix in 0..g {
                            let x =
                                start_w + pw as f32 * bin_w + (ix as f32 + 0.5) * bin_w / g as f32;
                            sum += bilinear_reference(map, h, w, c, ch, y, x);
                        }
                    }
                    out[((r * pool + ph) * pool + pw) * c + ch] = (sum / (g * g) as f64) as f32;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::tests::{assert_close, random_vec};
    use rand::{Rng, SeedableRng};

    #[test]
    fn constant_map_inside_gives_the_constant() {
        let (h, w, c) = (5, 6, 3);
        let map = vec![2.5; h * w * c];
        let out = roi_align(
            &map,
            h,
            w,
            c,
            &[BoxXyxy::new(8.0, 8.0, 72.0, 60.0)],
            RoiAlignParams::new(1.0 / 16.0, 7, 2),
            Par::Seq,
        );
        assert!(out.iter().all(|v| (v - 2.5).abs() < 1e-6));
    }

    #[test]
    fn linear_ramp_is_interpolated_exactly() {
        // f(y, x) = x at cell centres; a sub-pixel box inside the map samples f exactly.
        let (h, w, c) = (4, 8, 1);
        let map: Vec<f32> = (0..h * w).map(|i| (i % w) as f32).collect();
        // Box [2.25, 2.75] × [1, 2] in feature units (scale 1): one bin, two samples per edge.
        let b = BoxXyxy::new(2.25, 1.0, 2.75, 2.0);
        let out = roi_align(
            &map,
            h,
            w,
            c,
            &[b],
            RoiAlignParams::new(1.0, 1, 2),
            Par::Seq,
        );
        // Samples at x = 2.25 − 0.5 + (0.25, 0.75)·0.5 = 1.875, 2.125 → mean 2.0.
        assert!((out[0] - 2.0).abs() < 1e-6, "{}", out[0]);
    }

    #[test]
    fn fast_matches_reference_inside_at_borders_and_sub_pixel() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (h, w, c) = (6, 9, 5);
        let map = random_vec(&mut rng, h * w * c);
        let scale = 1.0 / 16.0;
        let (iw, ih) = (w as f32 * 16.0, h as f32 * 16.0);
        let mut boxes = vec![
            BoxXyxy::new(0.0, 0.0, iw, ih),         // the whole image
            BoxXyxy::new(-30.0, -20.0, 40.0, 30.0), // over the top-left border
            BoxXyxy::new(iw - 20.0, ih - 10.0, iw + 25.0, ih + 40.0), // over the bottom-right
            BoxXyxy::new(-60.0, 10.0, -20.0, 50.0), // entirely left of the map
            BoxXyxy::new(50.3, 40.1, 50.9, 40.4),   // sub-pixel at input scale
            BoxXyxy::new(100.0, 60.0, 100.0, 60.0), // degenerate (zero size)
            BoxXyxy::new(iw - 3.0, 5.0, iw + 3.0, 9.0), // straddles the right edge
        ];
        for _ in 0..40 {
            let cx = rng.random_range(-20.0..iw + 20.0);
            let cy = rng.random_range(-20.0..ih + 20.0);
            boxes.push(BoxXyxy::from_centre(
                cx,
                cy,
                rng.random_range(0.1..120.0),
                rng.random_range(0.1..120.0),
            ));
        }
        for (pool, g) in [(7, 2), (3, 1), (2, 3)] {
            let fast = roi_align(
                &map,
                h,
                w,
                c,
                &boxes,
                RoiAlignParams::new(scale, pool, g),
                Par::rayon(2),
            );
            let reference =
                roi_align_reference(&map, h, w, c, &boxes, RoiAlignParams::new(scale, pool, g));
            assert_close(&fast, &reference, 1e-5, "roi_align");
        }
        // Entirely outside beyond −1 cell: zero.
        let out = roi_align(
            &map,
            h,
            w,
            c,
            &[BoxXyxy::new(-80.0, -80.0, -40.0, -40.0)],
            RoiAlignParams::new(scale, 7, 2),
            Par::Seq,
        );
        assert!(out.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn one_by_one_map_and_single_row() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        for (h, w) in [(1, 1), (1, 5), (4, 1)] {
            let map = random_vec(&mut rng, h * w * 2);
            let boxes = [
                BoxXyxy::new(-4.0, -4.0, 20.0, 12.0),
                BoxXyxy::new(3.0, 2.0, 9.0, 5.0),
            ];
            let fast = roi_align(
                &map,
                h,
                w,
                2,
                &boxes,
                RoiAlignParams::new(0.25, 7, 2),
                Par::rayon(3),
            );
            let reference =
                roi_align_reference(&map, h, w, 2, &boxes, RoiAlignParams::new(0.25, 7, 2));
            assert_close(&fast, &reference, 1e-5, "roi_align small maps");
        }
    }
}
