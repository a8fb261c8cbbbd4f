//! The paper's evaluation (P@k, R@k under the rotated-Jaccard + angle rule, from
//! `sketchgrasp_world::metrics`) of a candle network on synthetic testA / testB scenes, run at the
//! end of training. `sketchgrasp eval` is the project's reference evaluation; this is the same
//! metric on the same kind of scenes, so a run reports its result without another tool.

use crate::error::Result;
use crate::infer::detect_with_features;
use crate::net::Network;
use crate::world_data::WorldSource;
use serde::Serialize;
use sketchgrasp_world::metrics::ranked_correctness;
use sketchgrasp_world::{Metrics, SketchSplit};

#[derive(Clone, Debug, Serialize)]
pub struct SplitResult {
    pub split: String,
    pub scenes: usize,
    pub metrics: Metrics,
}

/// Evaluate `net` on `scenes` evaluation scenes of `split` (one query per category present).
pub fn evaluate(
    net: &Network,
    source: &WorldSource,
    split: SketchSplit,
    scenes: usize,
) -> Result<SplitResult> {
    let mut per_query = Vec::new();
    for i in 0..scenes as u64 {
        let (scene, sample, cats) = source.eval_scene(split, i)?;
        let img = net.image_tensor(&sample.rgb, sample.height, sample.width)?;
        let fc = net.trunk(&img, false)?;
        for (q, query) in sample.queries.iter().enumerate() {
            let fs = net.sketch(&[&query.graph], false)?.get(0)?;
            let det = detect_with_features(net, &fc, &fs, sample.width, sample.height)?;
            let gts: Vec<_> = scene
                .instances_of(cats[q])
                .flat_map(|i| i.grasps.iter().copied())
                .collect();
            per_query.push(ranked_correctness(&det.grasps, &gts));
        }
    }
    Ok(SplitResult {
        split: split.name().to_string(),
        scenes,
        metrics: Metrics::from_queries(&per_query),
    })
}
