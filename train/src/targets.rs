//! Training targets of the paper's two losses: anchor sampling for L_gp (256 anchors, half
//! positive, IoU ≥ 0.7 positive — plus each ground truth's best anchors — and < 0.3 negative) and
//! ROI sampling for L_gd (512 ROIs, 25 % foreground at IoU ≥ 0.5, class = the matched grasp's
//! orientation bin, deltas to the matched box).

use crate::boxes::{encode, iou, BoxF};
use rand::seq::SliceRandom;
use rand::Rng;

pub struct RpnTargets {
    /// Sampled anchors and their labels (1 positive, 0 negative).
    pub sampled: Vec<u32>,
    pub labels: Vec<f32>,
    /// Positive anchors and their regression targets.
    pub positives: Vec<u32>,
    pub deltas: Vec<[f32; 4]>,
}

/// Per box, the best ground truth and its IoU (−1 when there is none).
fn best_match(boxes: &[BoxF], gts: &[BoxF]) -> Vec<(usize, f32)> {
    boxes
        .iter()
        .map(|b| {
            gts.iter()
                .enumerate()
                .map(|(g, gt)| (g, iou(b, gt)))
                .fold((0, -1.0), |acc, x| if x.1 > acc.1 { x } else { acc })
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
pub fn rpn_targets(
    anchors: &[BoxF],
    gts: &[BoxF],
    batch: usize,
    pos_fraction: f32,
    pos_iou: f32,
    neg_iou: f32,
    weights: &[f32; 4],
    rng: &mut impl Rng,
) -> RpnTargets {
    let matches = best_match(anchors, gts);
    // 1 positive, 0 negative, −1 ignored.
    let mut label: Vec<i8> = matches
        .iter()
        .map(|&(_, v)| {
            if v >= pos_iou {
                1
            } else if v < neg_iou {
                0
            } else {
                -1
            }
        })
        .collect();
    // Low-quality matches: every ground truth keeps the anchors that overlap it best.
    for gt in gts {
        let best = anchors.iter().map(|a| iou(a, gt)).fold(0.0f32, f32::max);
        if best <= 0.0 {
            continue;
        }
        for (i, a) in anchors.iter().enumerate() {
            if iou(a, gt) == best {
                label[i] = 1;
            }
        }
    }
    let mut pos: Vec<u32> = (0..anchors.len() as u32)
        .filter(|&i| label[i as usize] == 1)
        .collect();
    let mut neg: Vec<u32> = (0..anchors.len() as u32)
        .filter(|&i| label[i as usize] == 0)
        .collect();
    pos.shuffle(rng);
    neg.shuffle(rng);
    pos.truncate((batch as f32 * pos_fraction) as usize);
    neg.truncate(batch - pos.len());
    let deltas = pos
        .iter()
        .map(|&i| {
            // A positive anchor regresses to the ground truth it overlaps most.
            let a = &anchors[i as usize];
            let g = matches[i as usize].0;
            encode(a, &gts[g], weights)
        })
        .collect();
    let mut sampled = pos.clone();
    sampled.extend_from_slice(&neg);
    let mut labels = vec![1.0; pos.len()];
    labels.resize(sampled.len(), 0.0);
    RpnTargets {
        sampled,
        labels,
        positives: pos,
        deltas,
    }
}

pub struct RoiTargets {
    pub rois: Vec<BoxF>,
    pub classes: Vec<u32>,
    /// Foreground rows (into `rois`), their classes and regression targets.
    pub fg_rows: Vec<u32>,
    pub fg_classes: Vec<u32>,
    pub deltas: Vec<[f32; 4]>,
}

/// Sample ROIs from `proposals` plus the ground-truth boxes themselves (Faster R-CNN adds them so
/// the head sees perfect foreground early in training). `hard_negatives` (the other objects'
/// grasp boxes) are background that is always kept, up to half the background quota, unless one
/// overlaps a target grasp as foreground would: they teach the head which object the sketch means.
#[allow(clippy::too_many_arguments)]
pub fn roi_targets(
    proposals: &[BoxF],
    hard_negatives: &[BoxF],
    gts: &[BoxF],
    gt_classes: &[u32],
    batch: usize,
    fg_fraction: f32,
    fg_iou: f32,
    weights: &[f32; 4],
    rng: &mut impl Rng,
) -> RoiTargets {
    let mut cands: Vec<BoxF> = proposals.to_vec();
    cands.extend_from_slice(gts);
    let matches = best_match(&cands, gts);
    let mut fg: Vec<usize> = (0..cands.len())
        .filter(|&i| matches[i].1 >= fg_iou)
        .collect();
    let mut bg: Vec<usize> = (0..cands.len())
        .filter(|&i| matches[i].1 < fg_iou)
        .collect();
    fg.shuffle(rng);
    bg.shuffle(rng);
    fg.truncate((batch as f32 * fg_fraction) as usize);
    let bg_quota = batch - fg.len();
    let mut hard: Vec<BoxF> = hard_negatives
        .iter()
        .zip(best_match(hard_negatives, gts))
        .filter(|(_, m)| m.1 < fg_iou)
        .map(|(b, _)| *b)
        .collect();
    hard.shuffle(rng);
    hard.truncate(bg_quota / 2);
    bg.truncate(bg_quota - hard.len());
    let mut out = RoiTargets {
        rois: Vec::new(),
        classes: Vec::new(),
        fg_rows: Vec::new(),
        fg_classes: Vec::new(),
        deltas: Vec::new(),
    };
    for &i in &fg {
        let g = matches[i].0;
        out.fg_rows.push(out.rois.len() as u32);
        out.fg_classes.push(gt_classes[g]);
        out.deltas.push(encode(&cands[i], &gts[g], weights));
        out.classes.push(gt_classes[g]);
        out.rois.push(cands[i]);
    }
    for &i in &bg {
        out.classes.push(0);
        out.rois.push(cands[i]);
    }
    for b in hard {
        out.classes.push(0);
        out.rois.push(b);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn rpn_sampling_respects_thresholds_and_quota() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut anchors: Vec<BoxF> = (0..400)
            .map(|i| {
                let x = (i % 20) as f32 * 8.0;
                let y = (i / 20) as f32 * 8.0;
                [x, y, x + 16.0, y + 16.0]
            })
            .collect();
        anchors.push([100.0, 100.0, 116.0, 116.0]);
        let gts = vec![[101.0, 100.0, 117.0, 116.0], [10.0, 10.0, 12.0, 40.0]];
        let t = rpn_targets(&anchors, &gts, 64, 0.5, 0.7, 0.3, &[1.0; 4], &mut rng);
        assert!(t.sampled.len() == 64);
        for (&a, &l) in t.sampled.iter().zip(&t.labels) {
            let best = gts
                .iter()
                .map(|g| iou(&anchors[a as usize], g))
                .fold(0.0, f32::max);
            if l == 1.0 {
                assert!(t.positives.contains(&a));
            } else {
                assert!(best < 0.3, "negative anchor {a} has IoU {best}");
            }
        }
        // Both ground truths get a positive, the thin one through its best anchor.
        assert!(t.positives.contains(&400));
        assert!(t.positives.len() >= 2);
    }

    #[test]
    fn roi_sampling_labels_foreground_by_class() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let gts = vec![[10.0, 10.0, 50.0, 20.0]];
        let props = vec![[11.0, 10.0, 51.0, 20.0], [200.0, 200.0, 220.0, 210.0]];
        let t = roi_targets(
            &props,
            &[],
            &gts,
            &[7],
            512,
            0.25,
            0.5,
            &[10.0, 10.0, 5.0, 5.0],
            &mut rng,
        );
        assert_eq!(t.rois.len(), 3);
        assert_eq!(t.fg_rows.len(), 2);
        assert_eq!(t.fg_classes, vec![7, 7]);
        assert_eq!(t.classes.iter().filter(|&&c| c == 0).count(), 1);
    }

    #[test]
    fn a_higher_foreground_iou_makes_a_loosely_placed_roi_background() {
        let gts = vec![[10.0, 10.0, 50.0, 20.0]];
        // Shifted 8 px along the box: IoU 32/48 = 0.667.
        let props = vec![[18.0, 10.0, 58.0, 20.0]];
        assert!((iou(&props[0], &gts[0]) - 2.0 / 3.0).abs() < 1e-5);
        let label = |fg_iou: f32| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
            let t = roi_targets(&props, &[], &gts, &[5], 8, 0.5, fg_iou, &[1.0; 4], &mut rng);
            let row = t.rois.iter().position(|r| r == &props[0]).expect("sampled");
            t.classes[row]
        };
        assert_eq!(label(0.5), 5);
        assert_eq!(label(0.7), 0);
    }

    #[test]
    fn other_objects_grasps_are_kept_as_background() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let gts = vec![[10.0, 10.0, 50.0, 20.0]];
        // Plenty of easy background, so random sampling alone would rarely pick the hard ones.
        let props: Vec<BoxF> = (0..400)
            .map(|i| {
                let x = 100.0 + (i % 20) as f32 * 10.0;
                let y = 100.0 + (i / 20) as f32 * 6.0;
                [x, y, x + 12.0, y + 8.0]
            })
            .collect();
        // Two other objects' grasps, and one that coincides with the target's grasp (not a
        // negative: it must not be labelled background).
        let hard = vec![
            [60.0, 10.0, 90.0, 20.0],
            [10.0, 40.0, 40.0, 52.0],
            [10.0, 10.0, 50.0, 20.0],
        ];
        let t = roi_targets(
            &props,
            &hard,
            &gts,
            &[3],
            16,
            0.25,
            0.5,
            &[1.0; 4],
            &mut rng,
        );
        assert_eq!(t.rois.len(), 16);
        for h in &hard[..2] {
            let row = t
                .rois
                .iter()
                .position(|r| r == h)
                .expect("hard negative sampled");
            assert_eq!(t.classes[row], 0);
        }
        for (r, &c) in t.rois.iter().zip(&t.classes) {
            if iou(r, &gts[0]) >= 0.5 {
                assert_eq!(c, 3, "a box on the target grasp labelled {c}");
            }
        }
        // At most half the background quota goes to hard negatives.
        let few = roi_targets(
            &props,
            &hard[..2],
            &gts,
            &[3],
            4,
            0.25,
            0.5,
            &[1.0; 4],
            &mut rng,
        );
        let kept = few.rois.iter().filter(|r| hard[..2].contains(r)).count();
        assert_eq!(few.rois.len(), 4);
        assert!(
            kept <= 1,
            "{kept} hard negatives in a background quota of 3"
        );
    }
}
