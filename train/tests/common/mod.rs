//! Shared helpers for the training tests: the small models they train and compare.
#![allow(dead_code)]

use sketchgrasp_model::config::{ModelConfig, TrunkConfig};
use sketchgrasp_train::graph::SketchGraph;
use sketchgrasp_train::toy::ToySource;

/// A small detector at `width × height`: ResNet-18 of width 8, an RPN of width 32 with the given
/// anchors and proposal counts, an ROI head reducing to 8 channels with FC width 32. The sketch
/// encoder stays the paper's.
pub fn small_detector(
    (width, height): (usize, usize),
    anchor_scales: &[f32],
    anchor_ratios: &[f32],
    (pre_nms_top_n, post_nms_top_n): (usize, usize),
) -> ModelConfig {
    let mut c = ModelConfig::paper();
    c.input.width = width;
    c.input.height = height;
    c.trunk = TrunkConfig::resnet18(8);
    c.rpn.mid_channels = 32;
    c.rpn.anchor_scales = anchor_scales.to_vec();
    c.rpn.anchor_ratios = anchor_ratios.to_vec();
    c.rpn.pre_nms_top_n = pre_nms_top_n;
    c.rpn.post_nms_top_n = post_nms_top_n;
    c.roi_head.reduce_channels = 8;
    c.roi_head.fc_width = 32;
    c
}

/// The toy world's detector: 96 × 64, anchors 1, 2 × ratios 0.5, 2, 200 / 50 proposals.
pub fn toy_detector() -> ModelConfig {
    small_detector((96, 64), &[1.0, 2.0], &[0.5, 2.0], (200, 50))
}

/// The toy world at the toy detector's size.
pub fn toy() -> ToySource {
    ToySource {
        width: 96,
        height: 64,
        seed: 3,
    }
}

/// A polyline sketch graph: each node joined to the one before and the one after it.
pub fn chain(nodes: Vec<[f32; 2]>) -> sketchgrasp_train::error::Result<SketchGraph> {
    let n = nodes.len();
    let neighbours = (0..n)
        .map(|i| {
            [i.checked_sub(1), (i + 1 < n).then_some(i + 1)]
                .into_iter()
                .flatten()
                .collect()
        })
        .collect();
    SketchGraph::from_parts(nodes, neighbours)
}

/// The largest `|a - b|` over two tensors of one shape.
pub fn max_abs_diff(a: &candle_core::Tensor, b: &candle_core::Tensor) -> f32 {
    (a - b)
        .and_then(|d| d.abs()?.max_all()?.to_scalar::<f32>())
        .unwrap()
}
