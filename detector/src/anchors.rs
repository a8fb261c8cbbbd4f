//! RPN anchors, laid out exactly as `sketchgrasp_model::config` fixes.
//!
//! At feature cell `(ix, iy)` with stride `s` the centre is `(ix·s + (s−1)/2, iy·s + (s−1)/2)`; for
//! ratio `r = h/w` and scale `k` the size is `w = base·k/√r`, `h = base·k·√r`. Anchor
//! `a = ratio_index · n_scales + scale_index`; the flat index over the map is `(iy·W + ix)·A + a`,
//! which is also the row-major order of the RPN's NHWC outputs (channel `a` of pixel `iy·W + ix`).

use crate::boxes::BoxXyxy;
use sketchgrasp_model::config::RpnConfig;

/// The `A` anchor sizes `(w, h)` of one cell, in anchor order.
pub fn anchor_sizes(rpn: &RpnConfig) -> Vec<(f32, f32)> {
    let mut sizes = Vec::with_capacity(rpn.num_anchors());
    for &r in &rpn.anchor_ratios {
        let sr = r.sqrt();
        for &k in &rpn.anchor_scales {
            sizes.push((rpn.anchor_base * k / sr, rpn.anchor_base * k * sr));
        }
    }
    sizes
}

/// All anchors of an `fw × fh` feature map at `stride`, in flat index order.
pub fn grid_anchors(rpn: &RpnConfig, fw: usize, fh: usize, stride: usize) -> Vec<BoxXyxy> {
    let sizes = anchor_sizes(rpn);
    let s = stride as f32;
    let off = (s - 1.0) / 2.0;
    let mut out = Vec::with_capacity(fw * fh * sizes.len());
    for iy in 0..fh {
        for ix in 0..fw {
            let (cx, cy) = (ix as f32 * s + off, iy as f32 * s + off);
            for &(w, h) in &sizes {
                out.push(BoxXyxy::from_centre(cx, cy, w, h));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_model::config::ModelConfig;

    #[test]
    fn anchors_by_hand() {
        let rpn = ModelConfig::paper().rpn;
        let sizes = anchor_sizes(&rpn);
        assert_eq!(sizes.len(), 15);
        // Ratio 0.5 (index 0), scale 2: w = 32/√0.5 = 45.2548, h = 32·√0.5 = 22.6274.
        assert!((sizes[0].0 - 45.254_834).abs() < 1e-3 && (sizes[0].1 - 22.627_417).abs() < 1e-3);
        // Ratio 1 (index 1), scale 8 (index 2): 128 × 128, anchor 1·5 + 2 = 7.
        assert_eq!(sizes[7], (128.0, 128.0));
        // Ratio 2, scale 32: w = 512/√2, h = 512·√2; anchor 14.
        assert!((sizes[14].0 - 362.038_66).abs() < 1e-2 && (sizes[14].1 - 724.077_3).abs() < 1e-2);

        let grid = grid_anchors(&rpn, 3, 2, 16);
        assert_eq!(grid.len(), 3 * 2 * 15);
        // Cell (0, 0): centre (7.5, 7.5); anchor 7 is 128 × 128.
        assert_eq!(grid[7], BoxXyxy::new(-56.5, -56.5, 71.5, 71.5));
        // Cell (ix = 2, iy = 1): flat (1·3 + 2)·15 + 7, centre (39.5, 23.5).
        assert_eq!(grid[5 * 15 + 7], BoxXyxy::new(-24.5, -40.5, 103.5, 87.5));
        // Ratio 1, scale 2 at cell (1, 0): 32 × 32 around (23.5, 7.5).
        assert_eq!(grid[15 + 5], BoxXyxy::new(7.5, -8.5, 39.5, 23.5));
    }
}
