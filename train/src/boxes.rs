//! Box geometry shared by target assignment, proposal decoding and inference, following the
//! conventions of `sketchgrasp_model::config`: boxes `(x1, y1, x2, y2)` in input pixels, continuous
//! (no +1), R-CNN deltas `(dx, dy, dw, dh)` scaled by per-head box weights, `dw`/`dh` clamped at
//! ln(1000/16).

use sketchgrasp_model::config::RpnConfig;

pub type BoxF = [f32; 4];

/// Clamp on decoded log-size deltas, as torchvision: ln(1000/16).
pub fn delta_clamp() -> f32 {
    (1000.0f32 / 16.0).ln()
}

/// All anchors of a `fh × fw` feature map, in RPN channel order: anchor `a` outer, cell
/// `iy·fw + ix` inner (index `a·fh·fw + cell`).
pub fn anchors(rpn: &RpnConfig, stride: usize, fh: usize, fw: usize) -> Vec<BoxF> {
    let s = stride as f32;
    let mut out = Vec::with_capacity(rpn.num_anchors() * fh * fw);
    for &r in &rpn.anchor_ratios {
        for &k in &rpn.anchor_scales {
            let w = rpn.anchor_base * k / r.sqrt();
            let h = rpn.anchor_base * k * r.sqrt();
            for iy in 0..fh {
                for ix in 0..fw {
                    let cx = ix as f32 * s + (s - 1.0) / 2.0;
                    let cy = iy as f32 * s + (s - 1.0) / 2.0;
                    out.push([cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0]);
                }
            }
        }
    }
    out
}

pub fn area(b: &BoxF) -> f32 {
    (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0)
}

pub fn iou(a: &BoxF, b: &BoxF) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Deltas that move `from` onto `to`.
pub fn encode(from: &BoxF, to: &BoxF, weights: &[f32; 4]) -> [f32; 4] {
    let (fw, fh) = (from[2] - from[0], from[3] - from[1]);
    let (fx, fy) = (from[0] + 0.5 * fw, from[1] + 0.5 * fh);
    let (tw, th) = (to[2] - to[0], to[3] - to[1]);
    let (tx, ty) = (to[0] + 0.5 * tw, to[1] + 0.5 * th);
    [
        weights[0] * (tx - fx) / fw,
        weights[1] * (ty - fy) / fh,
        weights[2] * (tw / fw).ln(),
        weights[3] * (th / fh).ln(),
    ]
}

/// The box that `deltas` make of `from`.
pub fn decode(from: &BoxF, d: &[f32], weights: &[f32; 4]) -> BoxF {
    let (fw, fh) = (from[2] - from[0], from[3] - from[1]);
    let (fx, fy) = (from[0] + 0.5 * fw, from[1] + 0.5 * fh);
    let dx = d[0] / weights[0];
    let dy = d[1] / weights[1];
    let dw = (d[2] / weights[2]).min(delta_clamp());
    let dh = (d[3] / weights[3]).min(delta_clamp());
    let (cx, cy) = (fx + dx * fw, fy + dy * fh);
    let (w, h) = (fw * dw.exp(), fh * dh.exp());
    [cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h]
}

pub fn clip(b: &BoxF, width: f32, height: f32) -> BoxF {
    [
        b[0].clamp(0.0, width),
        b[1].clamp(0.0, height),
        b[2].clamp(0.0, width),
        b[3].clamp(0.0, height),
    ]
}

/// Greedy non-maximum suppression; `order` must be sorted by descending score. Returns kept
/// positions into `order`, at most `keep_max`.
pub fn nms(boxes: &[BoxF], order: &[usize], threshold: f32, keep_max: usize) -> Vec<usize> {
    let mut suppressed = vec![false; order.len()];
    let mut keep = Vec::new();
    for i in 0..order.len() {
        if suppressed[i] {
            continue;
        }
        keep.push(order[i]);
        if keep.len() >= keep_max {
            break;
        }
        let bi = &boxes[order[i]];
        for j in i + 1..order.len() {
            if !suppressed[j] && iou(bi, &boxes[order[j]]) > threshold {
                suppressed[j] = true;
            }
        }
    }
    keep
}

/// Indices sorting `scores` descending (NaN last), ties by index for determinism.
pub fn argsort_desc(scores: &[f32]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|&a, &b| {
        scores[b]
            .partial_cmp(&scores[a])
            .unwrap_or_else(|| scores[a].is_nan().cmp(&scores[b].is_nan()))
            .then(a.cmp(&b))
    });
    idx
}

/// One ROI Align (torchvision `aligned = true`) on an `fh × fw` feature map: ROI coordinates
/// times `spatial_scale` are feature-map cells, each ROI pools to `pool × pool` bins of
/// `sampling²` samples each.
///
/// Training's ROI Align ([`roi_align_matrix`], [`crate::roi_align::RoiTaps`]) is deliberately
/// independent of `sketchgrasp_detector`'s: the parity tests compare the two.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoiAlign {
    pub fh: usize,
    pub fw: usize,
    pub spatial_scale: f32,
    pub pool: usize,
    pub sampling: usize,
}

/// ROI Align as a dense interpolation matrix: row `(r·P + py)·P + px` holds the bilinear weights,
/// averaged over the `sampling²` samples of that bin, over the `fh·fw` cells of the feature map.
/// The naive reference of [`crate::roi_align::RoiTaps`], which training uses.
pub fn roi_align_matrix(rois: &[BoxF], align: RoiAlign) -> Vec<f32> {
    let RoiAlign {
        fh, fw, sampling, ..
    } = align;
    let cells = fh * fw;
    let mut m = vec![0.0f32; rois.len() * align.pool * align.pool * cells];
    let inv = 1.0 / (sampling * sampling) as f32;
    roi_samples(rois, align, |row, _, y, x| {
        for (c, w) in bilinear_taps(fh, fw, y, x).into_iter().flatten() {
            m[row * cells + c] += inv * w;
        }
    });
    m
}

/// Calls `f(row, sample, y, x)` for every sampling point of every ROI Align bin, in feature-map
/// coordinates: row `(r·P + py)·P + px`, sample `iy·sampling + ix`.
pub(crate) fn roi_samples(
    rois: &[BoxF],
    align: RoiAlign,
    mut f: impl FnMut(usize, usize, f32, f32),
) {
    let RoiAlign {
        spatial_scale,
        pool,
        sampling,
        ..
    } = align;
    for (r, roi) in rois.iter().enumerate() {
        let x0 = roi[0] * spatial_scale - 0.5;
        let y0 = roi[1] * spatial_scale - 0.5;
        let bw = (roi[2] * spatial_scale - 0.5 - x0) / pool as f32;
        let bh = (roi[3] * spatial_scale - 0.5 - y0) / pool as f32;
        for py in 0..pool {
            for px in 0..pool {
                let row = (r * pool + py) * pool + px;
                for iy in 0..sampling {
                    let y = y0 + py as f32 * bh + (iy as f32 + 0.5) * bh / sampling as f32;
                    for ix in 0..sampling {
                        let x = x0 + px as f32 * bw + (ix as f32 + 0.5) * bw / sampling as f32;
                        f(row, iy * sampling + ix, y, x);
                    }
                }
            }
        }
    }
}

/// torchvision's `bilinear_interpolate`: the four `(cell, weight)` taps of point `(y, x)` on an
/// `fh × fw` map, or `None` outside it.
pub(crate) fn bilinear_taps(fh: usize, fw: usize, y: f32, x: f32) -> Option<[(usize, f32); 4]> {
    if y < -1.0 || y > fh as f32 || x < -1.0 || x > fw as f32 {
        return None;
    }
    let (y_lo, y_hi, y) = axis_cells(y.max(0.0), fh);
    let (x_lo, x_hi, x) = axis_cells(x.max(0.0), fw);
    let (ly, lx) = (y - y_lo as f32, x - x_lo as f32);
    let (hy, hx) = (1.0 - ly, 1.0 - lx);
    Some([
        (y_lo * fw + x_lo, hy * hx),
        (y_lo * fw + x_hi, hy * lx),
        (y_hi * fw + x_lo, ly * hx),
        (y_hi * fw + x_hi, ly * lx),
    ])
}

/// Along one axis of `n` cells, the low and high cell that coordinate `v ≥ 0` lies between, and
/// `v` itself, which at or past the last cell is that cell (torchvision's edge rule).
fn axis_cells(v: f32, n: usize) -> (usize, usize, f32) {
    let lo = v as usize;
    if lo >= n - 1 {
        (n - 1, n - 1, (n - 1) as f32)
    } else {
        (lo, lo + 1, v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_decode_round_trip() {
        let w = [10.0, 10.0, 5.0, 5.0];
        let a = [10.0, 20.0, 50.0, 40.0];
        let b = [12.5, 18.0, 61.0, 47.0];
        let d = encode(&a, &b, &w);
        let back = decode(&a, &d, &w);
        for i in 0..4 {
            assert!((back[i] - b[i]).abs() < 1e-3, "{back:?} vs {b:?}");
        }
    }

    #[test]
    fn iou_of_known_boxes() {
        assert!((iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 0.0, 3.0, 2.0]) - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[2.0, 2.0, 3.0, 3.0]), 0.0);
    }

    #[test]
    fn anchor_layout_follows_the_contract() {
        let rpn = sketchgrasp_model::config::ModelConfig::paper().rpn;
        let a = anchors(&rpn, 16, 2, 3);
        assert_eq!(a.len(), 15 * 6);
        // Anchor 0 (ratio 0.5, scale 2) at cell (0, 0): centre 7.5, w = 32/√0.5, h = 32·√0.5.
        let w = 32.0 / 0.5f32.sqrt();
        assert!((a[0][2] - a[0][0] - w).abs() < 1e-4);
        assert!(((a[0][0] + a[0][2]) / 2.0 - 7.5).abs() < 1e-4);
        // Second cell in x is index 1, first cell of the second row is index 3.
        assert!(((a[1][0] + a[1][2]) / 2.0 - 23.5).abs() < 1e-4);
        assert!(((a[3][1] + a[3][3]) / 2.0 - 23.5).abs() < 1e-4);
        // Anchor 1 = ratio 0.5, scale 4.
        assert!((a[6][2] - a[6][0] - 2.0 * w).abs() < 1e-3);
    }

    #[test]
    fn roi_align_of_a_linear_ramp_is_the_bin_centre() {
        // Feature value = x (cell index along x); aligned sampling of a ramp gives the mean x of
        // the samples, i.e. the bin centre in feature coordinates minus the half-pixel offset.
        let (fh, fw) = (6, 8);
        let feat: Vec<f32> = (0..fh * fw).map(|i| (i % fw) as f32).collect();
        let roi = [16.0, 16.0, 80.0, 64.0];
        let pool = 2;
        let align = RoiAlign {
            fh,
            fw,
            spatial_scale: 1.0 / 16.0,
            pool,
            sampling: 2,
        };
        let m = roi_align_matrix(&[roi], align);
        for px in 0..pool {
            let row = &m[px * fh * fw..][..fh * fw];
            let v: f32 = row.iter().zip(&feat).map(|(a, b)| a * b).sum();
            let expect = 1.0 + (px as f32 + 0.5) * 2.0 - 0.5;
            assert!((v - expect).abs() < 1e-5, "{v} vs {expect}");
        }
    }

    #[test]
    fn nms_suppresses_overlaps() {
        let boxes = vec![
            [0.0, 0.0, 10.0, 10.0],
            [1.0, 0.0, 11.0, 10.0],
            [20.0, 20.0, 30.0, 30.0],
        ];
        let order = argsort_desc(&[0.9, 0.8, 0.7]);
        assert_eq!(nms(&boxes, &order, 0.5, 10), vec![0, 2]);
    }
}
