//! The paper's evaluation (P@k, R@k under the rotated-Jaccard + angle rule, from
//! `sketchgrasp_world::metrics`) of a candle network on synthetic testA / testB scenes, run at the
//! end of training. `sketchgrasp eval` is the project's reference evaluation; this is the same
//! metric on the same kind of scenes, so a run reports its result without another tool.

use crate::error::Result;
use crate::infer::detect_with_features;
use crate::net::Network;
use crate::world_data::WorldSource;
use candle_core::Tensor;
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

/// Evaluate `net` on a VMRD-layout dataset's `test` image set with its `split` sketches (what
/// `sketchgrasp eval --data DIR` scores, here with the candle network).
pub fn evaluate_dataset(
    net: &Network,
    root: &std::path::Path,
    split: SketchSplit,
) -> Result<SplitResult> {
    use crate::error::TrainError;
    use sketchgrasp_sketch::{PreprocessConfig, Sketch, Stroke};
    let data = |e: &dyn std::fmt::Display| TrainError::Data(format!("{}: {e}", root.display()));
    let (set, _) =
        sketchgrasp_world::eval::EvalSet::load(root, "test", split).map_err(|e| data(&e))?;
    let pre = PreprocessConfig::from(&net.config.sketch);
    let mut cached: Option<(String, Tensor, usize, usize)> = None;
    let (metrics, _) = set.evaluate(|q| -> Result<_> {
        if cached.as_ref().is_none_or(|c| c.0 != q.image_id) {
            let img = image::open(&q.image_path).map_err(|e| data(&e))?.to_rgb8();
            let (w, h) = (img.width() as usize, img.height() as usize);
            let rgb: Vec<f32> = img.as_raw().iter().map(|&v| v as f32 / 255.0).collect();
            let fc = net.trunk(&net.image_tensor(&rgb, h, w)?, false)?;
            cached = Some((q.image_id.to_string(), fc, w, h));
        }
        let (_, fc, w, h) = cached.as_ref().expect("set above");
        let sketch = Sketch::new(q.sketch.iter().map(|s| Stroke::new(s.clone())).collect());
        let graph = crate::dataset_data::graph_of(&sketch, &pre)?;
        let fs = net.sketch(&[&graph], false)?.get(0)?;
        Ok(detect_with_features(net, fc, &fs, *w, *h)?.grasps)
    })?;
    Ok(SplitResult {
        split: split.name().to_string(),
        scenes: set.images.len(),
        metrics,
    })
}
