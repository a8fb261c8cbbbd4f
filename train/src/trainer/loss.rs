//! The losses of one scene (per query: RPN and ROI head, L_gp + L_gd) and the RPN proposals.

use super::{AuxSeg, LossParts, TrainConfig};
use crate::boxes::{self, BoxF};
use crate::data::{grasp_box, Sample};
use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use crate::net::Network;
use crate::targets::{roi_targets, rpn_targets};
use candle_core::{DType, Tensor};
use rand_chacha::ChaCha8Rng;
use sketchgrasp_model::grasp::angle_to_class;

/// Smooth L1 with transition `beta`, summed: 0.5·min(d, β)²/β + (d − min(d, β)).
pub fn smooth_l1_sum(pred: &Tensor, target: &Tensor, beta: f64) -> Result<Tensor> {
    let d = (pred - target)?.abs()?;
    let m = d.clamp(0.0, beta)?;
    let quad = (m.sqr()? * (0.5 / beta))?;
    Ok((quad + (d - m)?)?.sum_all()?)
}

/// RPN proposals from one query's logits and deltas: top `pre` by score, decoded, clipped, small
/// boxes dropped, NMS, at most `post`. Returns boxes and scores (logits).
#[allow(clippy::too_many_arguments)]
pub fn proposals(
    net: &Network,
    logits: &[f32],
    deltas: &[f32],
    anchors: &[BoxF],
    width: usize,
    height: usize,
    pre: usize,
    post: usize,
) -> (Vec<BoxF>, Vec<f32>) {
    let rpn = &net.config.rpn;
    let order = boxes::argsort_desc(logits);
    let mut cand = Vec::new();
    let mut scores = Vec::new();
    for &i in order.iter().take(pre) {
        let b = boxes::decode(&anchors[i], &deltas[4 * i..4 * i + 4], &rpn.box_weights);
        let b = boxes::clip(&b, width as f32, height as f32);
        if b[2] - b[0] >= rpn.min_size && b[3] - b[1] >= rpn.min_size {
            cand.push(b);
            scores.push(logits[i]);
        }
    }
    let idx: Vec<usize> = (0..cand.len()).collect();
    let keep = boxes::nms(&cand, &idx, rpn.nms_threshold, post);
    (
        keep.iter().map(|&k| cand[k]).collect(),
        keep.iter().map(|&k| scores[k]).collect(),
    )
}

/// The loss of one scene: trunk once, then per query fusion, RPN, ROI head.
pub fn scene_loss(
    net: &Network,
    sample: &Sample,
    bn_extra: &[SketchGraph],
    cfg: &TrainConfig,
    rng: &mut ChaCha8Rng,
) -> Result<(Tensor, LossParts)> {
    scene_loss_with(net, None, sample, bn_extra, cfg, rng)
}

/// [`scene_loss`] plus, with `aux`, `cfg.aux_seg_weight` × the auxiliary segmentation loss.
pub fn scene_loss_with(
    net: &Network,
    aux: Option<&AuxSeg>,
    sample: &Sample,
    bn_extra: &[SketchGraph],
    cfg: &TrainConfig,
    rng: &mut ChaCha8Rng,
) -> Result<(Tensor, LossParts)> {
    sample.validate()?;
    let dev = &net.device;
    let img = net.image_tensor(&sample.rgb, sample.height, sample.width)?;
    let fc = net.trunk(&img, true)?;
    let (_, _, fh, fw) = fc.dims4()?;
    let queries: Vec<_> = sample.queries.iter().take(cfg.queries_per_image).collect();
    let mut graphs: Vec<&SketchGraph> = queries.iter().map(|q| &q.graph).collect();
    graphs.extend(
        bn_extra
            .iter()
            .take(cfg.sketch_bn_batch.saturating_sub(graphs.len())),
    );
    let fs = net.sketch(&graphs, true)?;
    let anchors = boxes::anchors(&net.config.rpn, net.config.trunk.stride(), fh, fw);
    let rcfg = &net.config.roi_head;
    let mut total: Option<Tensor> = None;
    let mut parts = LossParts::default();
    for (qi, q) in queries.iter().enumerate() {
        let f = net.fuse(&fc, &fs.get(qi)?)?;
        let rpn = net.rpn(&f)?;
        let gts: Vec<BoxF> = q.grasps.iter().map(grasp_box).collect();
        // The other objects' grasps: background for this query (all queries of the scene, also
        // those beyond `queries_per_image`).
        let others: Vec<BoxF> = if cfg.roi_other_negatives {
            sample
                .queries
                .iter()
                .filter(|o| !std::ptr::eq(*o, *q))
                .flat_map(|o| o.grasps.iter().map(grasp_box))
                .collect()
        } else {
            Vec::new()
        };
        let gt_classes: Vec<u32> = q
            .grasps
            .iter()
            .map(|g| angle_to_class(g.theta_deg) as u32)
            .collect();
        let t = rpn_targets(
            &anchors,
            &gts,
            cfg.rpn_batch,
            cfg.rpn_pos_fraction,
            cfg.rpn_pos_iou,
            cfg.rpn_neg_iou,
            &net.config.rpn.box_weights,
            rng,
        );
        let n_sampled = t.sampled.len().max(1) as f64;
        let sel = Tensor::from_vec(t.sampled.clone(), t.sampled.len(), dev)?;
        let labels = Tensor::from_vec(t.labels.clone(), t.labels.len(), dev)?;
        let l_rpn_cls = candle_nn::loss::binary_cross_entropy_with_logit(
            &rpn.logits.index_select(&sel, 0)?,
            &labels,
        )?;
        let l_rpn_box = if t.positives.is_empty() {
            Tensor::zeros((), DType::F32, dev)?
        } else {
            let pos = Tensor::from_vec(t.positives.clone(), t.positives.len(), dev)?;
            let target = Tensor::from_vec(
                t.deltas.iter().flatten().copied().collect::<Vec<f32>>(),
                (t.positives.len(), 4),
                dev,
            )?;
            (smooth_l1_sum(&rpn.deltas.index_select(&pos, 0)?, &target, 1.0 / 9.0)? / n_sampled)?
        };
        // Proposals come from the current RPN, without gradient (as in Faster R-CNN's
        // approximate joint training).
        let logits_v: Vec<f32> = rpn.logits.detach().to_vec1()?;
        let deltas_v: Vec<f32> = rpn.deltas.detach().flatten_all()?.to_vec1()?;
        let (props, _) = proposals(
            net,
            &logits_v,
            &deltas_v,
            &anchors,
            sample.width,
            sample.height,
            cfg.train_pre_nms,
            cfg.train_post_nms,
        );
        let rt = roi_targets(
            &props,
            &others,
            &gts,
            &gt_classes,
            cfg.roi_batch,
            cfg.roi_fg_fraction,
            cfg.roi_fg_iou,
            &rcfg.box_weights,
            rng,
        );
        let feats = net.roi_features(&f)?;
        let (cls, bbox) = net.roi_head(&feats, fh, fw, &rt.rois)?;
        let n_rois = rt.rois.len();
        let classes = Tensor::from_vec(rt.classes.clone(), n_rois, dev)?;
        let l_roi_cls = candle_nn::loss::cross_entropy(&cls, &classes)?;
        let l_roi_box = if rt.fg_rows.is_empty() {
            Tensor::zeros((), DType::F32, dev)?
        } else {
            let k = rcfg.num_classes as u32;
            let rows: Vec<u32> = rt
                .fg_rows
                .iter()
                .zip(&rt.fg_classes)
                .map(|(&r, &c)| r * k + c)
                .collect();
            let rows_t = Tensor::from_vec(rows, rt.fg_rows.len(), dev)?;
            let pred = bbox
                .reshape((n_rois * rcfg.num_classes, 4))?
                .index_select(&rows_t, 0)?;
            let target = Tensor::from_vec(
                rt.deltas.iter().flatten().copied().collect::<Vec<f32>>(),
                (rt.fg_rows.len(), 4),
                dev,
            )?;
            (smooth_l1_sum(&pred, &target, 1.0 / 9.0)? / n_rois as f64)?
        };
        let q_loss = (((&l_rpn_cls + &l_rpn_box)? + &l_roi_cls)? + &l_roi_box)?;
        parts.rpn_cls += l_rpn_cls.to_scalar::<f32>()?;
        parts.rpn_box += l_rpn_box.to_scalar::<f32>()?;
        parts.roi_cls += l_roi_cls.to_scalar::<f32>()?;
        parts.roi_box += l_roi_box.to_scalar::<f32>()?;
        total = Some(match total {
            None => q_loss,
            Some(t) => (t + q_loss)?,
        });
    }
    let nq = queries.len() as f32;
    let mut total = (total.ok_or_else(|| TrainError::BadSample("no query".into()))? / nq as f64)?;
    let aux_loss = aux.map(|a| a.loss(&fc, sample, net.config.trunk.stride()));
    if let Some(l) = aux_loss.transpose()?.flatten() {
        parts.aux_seg = l.to_scalar::<f32>()?;
        total = (total + (l * cfg.aux_seg_weight as f64)?)?;
    }
    parts.rpn_cls /= nq;
    parts.rpn_box /= nq;
    parts.roi_cls /= nq;
    parts.roi_box /= nq;
    parts.total = total.to_scalar::<f32>()?;
    Ok((total, parts))
}
