//! Camera frames to the network's input size, and grasps back to camera pixels.
//!
//! The network sees objects at the scale it was trained on only when the frame is resized to the
//! model's `input` width: a model trained at 320×240 (the default before 2026-12-19) scores R@1
//! 0.19 on 640×480 frames run at 640×480, against 0.52 at 320×240
//! (`models/default/MODEL_CARD.md`). [`input_size_for`] keeps the frame's aspect ratio (the
//! height rounded to a multiple of the trunk's stride);
//! [`resize_rgb8`] resamples with an area (box) filter, which averages every source pixel a
//! destination pixel covers: exact block means for integer factors, no aliasing when shrinking.

use crate::error::DetectorError;
use sketchgrasp_model::config::{ModelConfig, MAX_INPUT_SIDE};
use sketchgrasp_model::grasp::Grasp;
use std::borrow::Cow;

/// The size a `width × height` frame is resized to: the model's input width, the height that keeps
/// the aspect ratio, rounded to the nearest positive multiple of the trunk's stride.
pub fn input_size_for(cfg: &ModelConfig, width: usize, height: usize) -> (usize, usize) {
    let stride = cfg.trunk.stride();
    let w = cfg.input.width;
    if width == 0 || height == 0 {
        return (w, cfg.input.height);
    }
    let h = height as f64 * w as f64 / width as f64;
    let h = ((h / stride as f64).round() as usize).max(1) * stride;
    (w, h)
}

/// Fails when a `width × height` frame, resized to the model's input width, would exceed
/// [`MAX_INPUT_SIDE`] (a 1×20000 image would become 320×6,400,000): checked before anything is
/// allocated.
pub fn check_fitted(cfg: &ModelConfig, width: usize, height: usize) -> Result<(), DetectorError> {
    // The aspect ratio in f64 first: `height * w` cannot overflow there.
    let (fitted_w, fitted_h) = if width == 0 || height == 0 {
        (cfg.input.width, cfg.input.height)
    } else {
        let h = height as f64 * cfg.input.width as f64 / width as f64;
        if h > MAX_INPUT_SIDE as f64 {
            (cfg.input.width, h.round() as usize)
        } else {
            input_size_for(cfg, width, height)
        }
    };
    if fitted_w > MAX_INPUT_SIDE || fitted_h > MAX_INPUT_SIDE {
        return Err(DetectorError::ImageTooLarge {
            width,
            height,
            fitted_w,
            fitted_h,
            limit: MAX_INPUT_SIDE,
        });
    }
    Ok(())
}

/// A frame at the network's input size ([`input_size_for`]) and that size: borrowed when the frame
/// already has it, else resized.
pub fn fit_frame<'a>(
    cfg: &ModelConfig,
    rgb8: &'a [u8],
    width: usize,
    height: usize,
) -> (Cow<'a, [u8]>, (usize, usize)) {
    let (w, h) = input_size_for(cfg, width, height);
    if (w, h) == (width, height) {
        (Cow::Borrowed(rgb8), (w, h))
    } else {
        (Cow::Owned(resize_rgb8(rgb8, width, height, w, h)), (w, h))
    }
}

/// Per destination index: the source indices it covers and their weights (summing to 1).
fn footprints(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let (lo, hi) = (d as f64 * scale, (d + 1) as f64 * scale);
            let mut taps = Vec::new();
            let mut s = lo.floor() as usize;
            while (s as f64) < hi && s < src {
                let overlap = (hi.min((s + 1) as f64) - lo.max(s as f64)).max(0.0);
                if overlap > 0.0 {
                    taps.push((s, (overlap / scale) as f32));
                }
                s += 1;
            }
            taps
        })
        .collect()
}

/// Area-resamples interleaved RGB8 (`sh·sw·3` bytes, row-major) to `dw × dh`. The same size returns
/// a copy.
pub fn resize_rgb8(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<u8> {
    assert_eq!(src.len(), sw * sh * 3, "an {sw}×{sh} RGB8 image");
    if (sw, sh) == (dw, dh) {
        return src.to_vec();
    }
    let (fx, fy) = (footprints(sw, dw), footprints(sh, dh));
    // Rows first, into f32, then columns: separable, as the box filter is.
    let mut rows = vec![0.0f32; sh * dw * 3];
    for y in 0..sh {
        let line = &src[y * sw * 3..(y + 1) * sw * 3];
        let out = &mut rows[y * dw * 3..(y + 1) * dw * 3];
        for (x, taps) in fx.iter().enumerate() {
            for &(s, wt) in taps {
                for c in 0..3 {
                    out[x * 3 + c] += wt * line[s * 3 + c] as f32;
                }
            }
        }
    }
    let mut dst = vec![0u8; dw * dh * 3];
    for (y, taps) in fy.iter().enumerate() {
        let out = &mut dst[y * dw * 3..(y + 1) * dw * 3];
        for (i, o) in out.iter_mut().enumerate() {
            let v: f32 = taps.iter().map(|&(s, wt)| wt * rows[s * dw * 3 + i]).sum();
            *o = v.round().clamp(0.0, 255.0) as u8;
        }
    }
    dst
}

/// A grasp found on the network's `net_w × net_h` input, in the pixels of the `frame_w × frame_h`
/// frame it was resized from. Sizes scale by the geometric mean of the two factors, which
/// [`input_size_for`] keeps within one stride of each other.
pub fn to_frame(g: &Grasp, net: (usize, usize), frame: (usize, usize)) -> Grasp {
    let sx = frame.0 as f32 / net.0 as f32;
    let sy = frame.1 as f32 / net.1 as f32;
    let s = (sx * sy).sqrt();
    Grasp {
        x: g.x * sx,
        y: g.y * sy,
        w: g.w * s,
        h: g.h * s,
        ..*g
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn a_frame_whose_fitted_height_is_unbounded_is_refused_before_any_allocation() {
        let mut cfg = ModelConfig::paper();
        (cfg.input.width, cfg.input.height) = (320, 240);
        assert!(check_fitted(&cfg, 640, 480).is_ok());
        assert!(
            check_fitted(&cfg, 1, 12).is_ok(),
            "320x3840 is within the limit"
        );
        let err = check_fitted(&cfg, 1, 20_000).unwrap_err().to_string();
        assert!(
            err.contains("1×20000") && err.contains("320×6400000") && err.contains("4096"),
            "{err}"
        );
        assert!(check_fitted(&cfg, 1, usize::MAX).is_err());
    }

    /// The literal area filter: each destination pixel is the integral of the source image (a
    /// piecewise-constant function) over its footprint, divided by the footprint's area.
    fn reference(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f64> {
        let (sx, sy) = (sw as f64 / dw as f64, sh as f64 / dh as f64);
        let mut out = vec![0.0; dw * dh * 3];
        for y in 0..dh {
            for x in 0..dw {
                let (x0, x1, y0, y1) = (
                    x as f64 * sx,
                    (x + 1) as f64 * sx,
                    y as f64 * sy,
                    (y + 1) as f64 * sy,
                );
                for j in 0..sh {
                    let oy = (y1.min(j as f64 + 1.0) - y0.max(j as f64)).max(0.0);
                    for i in 0..sw {
                        let ox = (x1.min(i as f64 + 1.0) - x0.max(i as f64)).max(0.0);
                        for c in 0..3 {
                            out[(y * dw + x) * 3 + c] +=
                                ox * oy * src[(j * sw + i) * 3 + c] as f64 / (sx * sy);
                        }
                    }
                }
            }
        }
        out
    }

    fn random_image(w: usize, h: usize, seed: u64) -> Vec<u8> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..w * h * 3).map(|_| rng.random()).collect()
    }

    #[test]
    fn matches_the_literal_area_integral() {
        for (k, (sw, sh, dw, dh)) in [
            (17, 11, 8, 5),
            (12, 9, 5, 7),
            (7, 5, 13, 9),
            (40, 30, 40, 30),
        ]
        .into_iter()
        .enumerate()
        {
            let src = random_image(sw, sh, k as u64);
            let got = resize_rgb8(&src, sw, sh, dw, dh);
            let want = reference(&src, sw, sh, dw, dh);
            for (i, (&g, &w)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g as f64 - w).abs() <= 0.5 + 1e-3,
                    "{sw}×{sh} → {dw}×{dh}, byte {i}: {g} against {w}"
                );
            }
        }
    }

    #[test]
    fn halving_averages_two_by_two_blocks() {
        let src = random_image(8, 6, 9);
        let got = resize_rgb8(&src, 8, 6, 4, 3);
        for y in 0..3 {
            for x in 0..4 {
                for c in 0..3 {
                    let px = |i: usize, j: usize| src[((2 * y + j) * 8 + 2 * x + i) * 3 + c] as f32;
                    let mean = (px(0, 0) + px(1, 0) + px(0, 1) + px(1, 1)) / 4.0;
                    assert!((got[(y * 4 + x) * 3 + c] as f32 - mean).abs() <= 0.5 + 1e-4);
                }
            }
        }
    }

    #[test]
    fn input_size_keeps_the_aspect_on_the_stride_grid() {
        let mut cfg = ModelConfig::paper();
        cfg.input.width = 320;
        cfg.input.height = 240;
        cfg.trunk.output_stride = 8;
        assert_eq!(input_size_for(&cfg, 640, 480), (320, 240));
        assert_eq!(input_size_for(&cfg, 320, 240), (320, 240));
        assert_eq!(input_size_for(&cfg, 160, 120), (320, 240));
        // 1280×720 → 320×180, rounded to 184 on the stride-8 grid.
        assert_eq!(input_size_for(&cfg, 1280, 720), (320, 184));
        cfg.trunk.output_stride = 16;
        assert_eq!(input_size_for(&cfg, 1280, 720), (320, 176));
        // A frame of the input size is borrowed, not copied.
        let frame = random_image(320, 240, 1);
        let (fitted, size) = fit_frame(&cfg, &frame, 320, 240);
        assert!(matches!(fitted, Cow::Borrowed(_)) && size == (320, 240));
        let big = random_image(640, 480, 2);
        let (fitted, size) = fit_frame(&cfg, &big, 640, 480);
        assert!(
            matches!(fitted, Cow::Owned(_)) && size == (320, 240) && fitted.len() == frame.len()
        );
    }

    #[test]
    fn grasps_scale_back_to_the_frame() {
        let g = Grasp {
            x: 100.0,
            y: 50.0,
            w: 20.0,
            h: 8.0,
            theta_deg: 30.0,
            score: 0.9,
        };
        let f = to_frame(&g, (320, 240), (640, 480));
        assert_eq!((f.x, f.y, f.w, f.h), (200.0, 100.0, 40.0, 16.0));
        assert_eq!((f.theta_deg, f.score), (30.0, 0.9));
        assert_eq!(to_frame(&g, (320, 240), (320, 240)), g);
    }
}
