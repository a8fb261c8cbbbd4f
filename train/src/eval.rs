//! A quick recall-at-k during and after training: for each query, are any of the top-k detected
//! grasps correct under a caller-supplied rule (the world's `is_correct` for the synthetic world)?

use crate::data::Sample;
use crate::error::Result;
use crate::infer::detect_with_features;
use crate::net::Network;
use sketchgrasp_model::grasp::Grasp;

/// R@1 and R@k over `scenes`; `correct(scene_index, query_index, grasp)` judges one grasp.
pub fn recall(
    net: &Network,
    scenes: &[Sample],
    k: usize,
    correct: &dyn Fn(usize, usize, &Grasp) -> bool,
) -> Result<(f32, f32, usize)> {
    let (mut hit1, mut hitk, mut n) = (0usize, 0usize, 0usize);
    for (si, s) in scenes.iter().enumerate() {
        let img = net.image_tensor(&s.rgb, s.height, s.width)?;
        let fc = net.trunk(&img, false)?;
        let graphs: Vec<_> = s.queries.iter().map(|q| &q.graph).collect();
        let fs = net.sketch(&graphs, false)?;
        for qi in 0..s.queries.len() {
            let det = detect_with_features(net, &fc, &fs.get(qi)?, s.width, s.height)?;
            n += 1;
            if det.grasps.first().is_some_and(|g| correct(si, qi, g)) {
                hit1 += 1;
            }
            if det.grasps.iter().take(k).any(|g| correct(si, qi, g)) {
                hitk += 1;
            }
        }
    }
    let d = n.max(1) as f32;
    Ok((hit1 as f32 / d, hitk as f32 / d, n))
}
