//! Several views of one query fused into one ranking: test-time mirroring and model ensembles.
//!
//! A view is a head with its Fc and folded query; a mirrored view ran on the left-right mirrored
//! frame. Every view's RPN outputs are brought into the frame's anchor grid (a mirrored view's cell
//! `ix` is cell `W − 1 − ix`, its `dx` negated) and averaged; one set of proposals comes from the
//! average. Each view then pools its own Fc at those proposals (mirrored for a mirrored view), and
//! the ROI head's class probabilities and box deltas are averaged, a mirrored view's orientation
//! classes mapped `θ → 180° − θ` and its `dx` negated. The decode is the head's own.
//!
//! The views must share the input size, the trunk stride, the anchors and the orientation classes;
//! their trunks and ROI heads may differ.

use crate::boxes::BoxXyxy;
use crate::decode::softmax;
use crate::error::DetectorError;
use crate::head::{FoldedQuery, GraspHead, RoiOutput, RpnMaps};
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_model::TensorView;

/// One view of the query: a head, the Fc it reads, the folded sketch, and whether its frame was
/// mirrored left-right.
pub struct View<'a> {
    pub head: &'a GraspHead,
    pub fc: TensorView<'a>,
    pub query: &'a FoldedQuery,
    pub mirrored: bool,
}

/// The frame mirrored left-right (`rgb8`, `width × height × 3`).
pub fn mirror_rgb8(rgb8: &[u8], width: usize, height: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(rgb8.len());
    for row in rgb8.chunks_exact(width * 3).take(height) {
        for px in row.chunks_exact(3).rev() {
            out.extend_from_slice(px);
        }
    }
    out
}

/// A box mirrored in an image `width` pixels wide (`x → width − x`, as the training's flip).
pub fn mirror_box(b: &BoxXyxy, width: f32) -> BoxXyxy {
    BoxXyxy::new(width - b.x2, b.y1, width - b.x1, b.y2)
}

/// The orientation class a mirrored view's class `c` stands for: bins of `180° / n`, class `n`
/// being 0°, map `θ → 180° − θ`. Class 0 (background) stays.
pub fn mirror_class(c: usize, num_classes: usize) -> usize {
    let n = num_classes - 1;
    match c {
        0 => 0,
        c if c == n => n,
        c => n - c,
    }
}

/// A mirrored view's RPN maps in the frame's anchor grid. The mirrored image's anchor at cell
/// `W − 1 − ix` lands one pixel right of the frame's anchor at `ix` (centres at `i·s + (s − 1)/2`,
/// mirror `x → W·s − x`), so `dx` gains `wx / anchor width`.
fn mirror_rpn(head: &GraspHead, maps: &RpnMaps) -> RpnMaps {
    let rpn = &head.config().rpn;
    let sizes = crate::anchors::anchor_sizes(rpn);
    let a = sizes.len();
    let wx = rpn.box_weights[0];
    let mut out = maps.clone();
    for iy in 0..maps.h {
        for ix in 0..maps.w {
            let dst = iy * maps.w + ix;
            let src = iy * maps.w + (maps.w - 1 - ix);
            out.objectness[dst * a..(dst + 1) * a]
                .copy_from_slice(&maps.objectness[src * a..(src + 1) * a]);
            for (k, &(aw, _)) in sizes.iter().enumerate() {
                let (d, s) = (4 * (dst * a + k), 4 * (src * a + k));
                out.deltas[d] = -maps.deltas[s] + wx / aw;
                out.deltas[d + 1..d + 4].copy_from_slice(&maps.deltas[s + 1..s + 4]);
            }
        }
    }
    out
}

/// Per ROI: the class probabilities and the deltas, a mirrored view's in the frame's classes.
fn view_roi(out: &RoiOutput, k: usize, mirrored: bool) -> (Vec<f32>, Vec<f32>) {
    let n = out.class_logits.len() / k;
    let mut probs = Vec::with_capacity(n * k);
    for row in out.class_logits.chunks_exact(k) {
        probs.extend(softmax(row));
    }
    if !mirrored {
        return (probs, out.box_deltas.clone());
    }
    let mut p = vec![0.0; n * k];
    let mut d = vec![0.0; n * 4 * k];
    for i in 0..n {
        for c in 0..k {
            let m = mirror_class(c, k);
            p[i * k + m] = probs[i * k + c];
            let (src, dst) = (&out.box_deltas[(i * k + c) * 4..], (i * k + m) * 4);
            d[dst] = -src[0];
            d[dst + 1..dst + 4].copy_from_slice(&src[1..4]);
        }
    }
    (p, d)
}

fn check_compatible(first: &GraspHead, other: &GraspHead) -> Result<(), DetectorError> {
    let (a, b) = (first.config(), other.config());
    let same = a.input.width == b.input.width
        && a.input.height == b.input.height
        && a.trunk.stride() == b.trunk.stride()
        && a.rpn == b.rpn
        && a.roi_head.num_classes == b.roi_head.num_classes;
    if same {
        Ok(())
    } else {
        Err(DetectorError::Unsupported {
            what: "an ensemble of these models".into(),
            why: "its members must share the input size, the trunk stride, the RPN settings and \
                  the orientation classes"
                .into(),
        })
    }
}

/// The views' fused top-k grasps in the frame's pixels (as the network saw it), best first.
pub fn detect_views(views: &[View<'_>], top_k: usize) -> Result<Vec<Grasp>, DetectorError> {
    let Some(first) = views.first() else {
        return Err(DetectorError::Unsupported {
            what: "an ensemble of no views".into(),
            why: "give at least one model".into(),
        });
    };
    let head0 = first.head;
    for v in views {
        check_compatible(head0, v.head)?;
    }
    // RPN: mean logits and deltas over the views, in the frame's grid.
    let mut mean: Option<RpnMaps> = None;
    for v in views {
        let maps = v.head.rpn_forward(v.fc, v.query)?;
        let maps = if v.mirrored {
            mirror_rpn(v.head, &maps)
        } else {
            maps
        };
        match &mut mean {
            None => mean = Some(maps),
            Some(m) => {
                if (m.h, m.w) != (maps.h, maps.w) {
                    return Err(DetectorError::ImageFeatureShape {
                        channels: v.head.channels(),
                        got: format!("a {}×{} map beside {}×{}", maps.h, maps.w, m.h, m.w),
                    });
                }
                m.objectness
                    .iter_mut()
                    .zip(&maps.objectness)
                    .for_each(|(a, b)| *a += b);
                m.deltas
                    .iter_mut()
                    .zip(&maps.deltas)
                    .for_each(|(a, b)| *a += b);
            }
        }
    }
    let mut mean = mean.expect("at least one view");
    let inv = 1.0 / views.len() as f32;
    mean.objectness.iter_mut().for_each(|x| *x *= inv);
    mean.deltas.iter_mut().for_each(|x| *x *= inv);
    let proposals = head0.proposals(&mean);
    let n = proposals.boxes.len();
    let k = head0.config().roi_head.num_classes;
    let width = (mean.w * head0.config().trunk.stride()) as f32;
    // ROI head: each view pools its own Fc; mean probabilities and deltas.
    let mut probs = vec![0.0f32; n * k];
    let mut deltas = vec![0.0f32; n * 4 * k];
    for v in views {
        let boxes: Vec<BoxXyxy> = if v.mirrored {
            proposals
                .boxes
                .iter()
                .map(|b| mirror_box(b, width))
                .collect()
        } else {
            proposals.boxes.clone()
        };
        let feats = v.head.roi_features(v.fc, v.query, &boxes)?;
        let out = v.head.roi_predict(&feats, n);
        let (p, d) = view_roi(&out, k, v.mirrored);
        probs.iter_mut().zip(&p).for_each(|(a, b)| *a += b * inv);
        deltas.iter_mut().zip(&d).for_each(|(a, b)| *a += b * inv);
    }
    // The decode takes logits: ln p gives back p under its softmax.
    let roi = RoiOutput {
        class_logits: probs
            .iter()
            .map(|p| p.max(f32::MIN_POSITIVE).ln())
            .collect(),
        box_deltas: deltas,
    };
    Ok(head0.decode(&proposals, &roi, mean.h, mean.w, top_k))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Network;
    use sketchgrasp_model::config::ModelConfig;
    use sketchgrasp_sketch::{Sketch, Stroke};

    fn small_config() -> ModelConfig {
        let mut cfg = ModelConfig::from_toml_str(include_str!("../../models/default/model.toml"))
            .expect("shipped config parses");
        cfg.input.width = 64;
        cfg.input.height = 48;
        cfg
    }

    fn frame(w: usize, h: usize) -> Vec<u8> {
        (0..w * h * 3)
            .map(|i| ((i * 37 + i / 7) % 251) as u8)
            .collect()
    }

    fn sketch() -> Sketch {
        Sketch::new(vec![Stroke::new(vec![
            [10.0, 10.0],
            [60.0, 20.0],
            [80.0, 90.0],
            [20.0, 70.0],
        ])])
    }

    fn view<'a>(
        net: &'a Network,
        fc: &'a sketchgrasp_model::Tensor,
        query: &'a FoldedQuery,
        mirrored: bool,
    ) -> View<'a> {
        View {
            head: net.head(),
            fc: fc.view(),
            query,
            mirrored,
        }
    }

    fn mirror_grasp(g: &Grasp, width: f32) -> Grasp {
        Grasp {
            x: width - g.x,
            theta_deg: sketchgrasp_model::grasp::wrap_angle_deg(180.0 - g.theta_deg),
            ..*g
        }
    }

    fn assert_grasps_close(a: &[Grasp], b: &[Grasp], tol: f32) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            let d = [
                x.x - y.x,
                x.y - y.y,
                x.w - y.w,
                x.h - y.h,
                x.score - y.score,
            ];
            assert!(
                d.iter().all(|v| v.abs() <= tol) && x.theta_deg == y.theta_deg,
                "{x:?} vs {y:?}"
            );
        }
    }

    #[test]
    fn mirror_class_maps_angles_to_their_mirror() {
        use sketchgrasp_model::grasp::class_to_angle;
        for c in 1..19 {
            let m = mirror_class(c, 19);
            let want = sketchgrasp_model::grasp::wrap_angle_deg(180.0 - class_to_angle(c));
            assert_eq!(class_to_angle(m), want, "class {c}");
            assert_eq!(mirror_class(m, 19), c);
        }
        assert_eq!(mirror_class(0, 19), 0);
    }

    #[test]
    fn mirror_rgb8_reverses_each_row() {
        let img = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12];
        assert_eq!(
            mirror_rgb8(&img, 2, 2),
            [4, 5, 6, 1, 2, 3, 10, 11, 12, 7, 8, 9]
        );
    }

    #[test]
    fn one_plain_view_is_the_plain_detection() {
        let cfg = small_config();
        let net = Network::random(&cfg, 11).unwrap();
        let fc = net.encode_image(&frame(64, 48), 64, 48).unwrap();
        let q = net
            .fold_query(&net.encode_sketch(&sketch()).unwrap())
            .unwrap();
        let plain = net.detect(fc.view(), &q, 20).unwrap();
        assert!(!plain.is_empty());
        let once = [view(&net, &fc, &q, false)];
        assert_grasps_close(&detect_views(&once, 20).unwrap(), &plain, 1e-4);
        // The same view twice averages to itself.
        let twice = [false, false].map(|mirrored| view(&net, &fc, &q, mirrored));
        assert_grasps_close(&detect_views(&twice, 20).unwrap(), &plain, 1e-4);
    }

    #[test]
    fn one_mirrored_view_is_the_mirrored_frames_detection_mirrored_back() {
        let cfg = small_config();
        let net = Network::random(&cfg, 12).unwrap();
        let mirrored = mirror_rgb8(&frame(64, 48), 64, 48);
        let fc = net.encode_image(&mirrored, 64, 48).unwrap();
        let q = net
            .fold_query(&net.encode_sketch(&sketch()).unwrap())
            .unwrap();
        let want: Vec<Grasp> = net
            .detect(fc.view(), &q, 20)
            .unwrap()
            .iter()
            .map(|g| mirror_grasp(g, 64.0))
            .collect();
        assert!(!want.is_empty());
        let once = [view(&net, &fc, &q, true)];
        assert_grasps_close(&detect_views(&once, 20).unwrap(), &want, 1e-3);
    }

    #[test]
    fn a_mirror_config_encodes_both_views_in_one_batch_and_detects_as_their_ensemble() {
        let mut cfg = small_config();
        cfg.inference.mirror = true;
        let net = Network::random(&cfg, 13).unwrap();
        let img = frame(64, 48);
        let both = net.encode_views(&img, 64, 48).unwrap();
        let plain = net.encode_image(&img, 64, 48).unwrap();
        let flipped = net
            .encode_image(&mirror_rgb8(&img, 64, 48), 64, 48)
            .unwrap();
        assert_eq!(both.shape().n, 2);
        let (a, b) = both.data().split_at(plain.data().len());
        for (got, want) in [(a, plain.data()), (b, flipped.data())] {
            let worst = got
                .iter()
                .zip(want)
                .map(|(g, w)| (g - w).abs() / (1.0 + w.abs()))
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "batched view differs by {worst}");
        }
        let q = net
            .fold_query(&net.encode_sketch(&sketch()).unwrap())
            .unwrap();
        let views = [
            view(&net, &plain, &q, false),
            view(&net, &flipped, &q, true),
        ];
        let want = detect_views(&views, 20).unwrap();
        assert!(!want.is_empty());
        assert_grasps_close(&net.detect(both.view(), &q, 20).unwrap(), &want, 1e-3);
        // The frame path follows the config; the single path gives one view whatever it says.
        assert_eq!(net.encode_frame(&img, 64, 48).unwrap().0.shape().n, 2);
        assert_eq!(
            net.encode_frame_single(&img, 64, 48).unwrap().0.shape().n,
            1
        );
    }

    #[test]
    fn three_views_of_fc_are_refused_by_name() {
        let cfg = small_config();
        let net = Network::random(&cfg, 14).unwrap();
        let q = net
            .fold_query(&net.encode_sketch(&sketch()).unwrap())
            .unwrap();
        let c = net.head().channels();
        let fc = sketchgrasp_model::Tensor::zeros(sketchgrasp_model::Nhwc::new(3, 6, 8, c));
        let err = net.detect(fc.view(), &q, 5).unwrap_err().to_string();
        assert!(err.contains("inference.mirror"), "{err}");
    }

    #[test]
    fn members_of_another_anchor_layout_are_refused() {
        let cfg = small_config();
        let mut other = cfg.clone();
        other.rpn.anchor_base *= 2.0;
        let (a, b) = (
            Network::random(&cfg, 1).unwrap(),
            Network::random(&other, 2).unwrap(),
        );
        let fc = a.encode_image(&frame(64, 48), 64, 48).unwrap();
        let fs = a.encode_sketch(&sketch()).unwrap();
        let (qa, qb) = (a.fold_query(&fs).unwrap(), b.fold_query(&fs).unwrap());
        let views = [view(&a, &fc, &qa, false), view(&b, &fc, &qb, false)];
        let err = detect_views(&views, 5).unwrap_err().to_string();
        assert!(err.contains("RPN settings"), "{err}");
    }
}
