//! Probe: the validation R@1 of a model run by the candle network with the trunk's BatchNorm in
//! eval mode (running statistics, as the runtime) or in train mode (each image's own statistics,
//! as in training).
//!
//! `cargo run --release -p sketchgrasp-train --example bn_probe -- MODEL DATA IMAGE_SET SPLIT eval|train`

use anyhow::Context;
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_sketch::{PreprocessConfig, Sketch, Stroke};
use sketchgrasp_train::dataset_data::graph_of;
use sketchgrasp_train::infer::detect_with_features;
use sketchgrasp_train::trainer::load_model;
use sketchgrasp_world::eval::{EvalSet, Query};
use sketchgrasp_world::SketchSplit;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let net = load_model(a[1].as_ref())?;
    let split = SketchSplit::from_name(&a[4]).context("split")?;
    let (set, _) = EvalSet::load(a[2].as_ref(), &a[3], split)?;
    let train_bn = match a[5].as_str() {
        "train" => true,
        "eval" => false,
        other => anyhow::bail!("mode `{other}`: eval or train"),
    };
    let pre = PreprocessConfig::from(&net.config.sketch);
    let mut cached: Option<(String, candle_core::Tensor, usize, usize)> = None;
    let (m, _) = set.evaluate(|q: &Query| -> anyhow::Result<Vec<Grasp>> {
        if cached.as_ref().is_none_or(|c| c.0 != q.image_id) {
            let img = image::open(&q.image_path)?.to_rgb8();
            let (w, h) = (img.width() as usize, img.height() as usize);
            let rgb: Vec<f32> = img.as_raw().iter().map(|&v| v as f32 / 255.0).collect();
            let t = net.image_tensor(&rgb, h, w)?;
            let fc = net.trunk(&t, train_bn)?;
            cached = Some((q.image_id.to_string(), fc, w, h));
        }
        let (_, fc, w, h) = cached.as_ref().expect("set above");
        let sketch = Sketch::new(q.sketch.iter().map(|s| Stroke::new(s.clone())).collect());
        let graph = graph_of(&sketch, &pre)?;
        let fs = net.sketch(&[&graph], false)?.get(0)?;
        let mut g = detect_with_features(&net, fc, &fs, *w, *h)?.grasps;
        g.truncate(10);
        Ok(g)
    })?;
    println!(
        "trunk BatchNorm in {} mode: R@1 {:.2} R@3 {:.2} R@5 {:.2} R@10 {:.2} ({} queries)",
        a[5],
        100.0 * m.recall[0],
        100.0 * m.recall[1],
        100.0 * m.recall[2],
        100.0 * m.recall[3],
        m.queries
    );
    Ok(())
}
