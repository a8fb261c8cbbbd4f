//! Shared helpers for the detector's integration tests.

use sketchgrasp_model::config::{ModelConfig, TrunkConfig};

/// A small network: C = 16, M = 8, R = 4, F = 16, the paper's anchors and 19 classes.
pub fn small_config() -> ModelConfig {
    let mut cfg = ModelConfig::paper();
    cfg.trunk = TrunkConfig::resnet18(4);
    cfg.sketch.hidden = 8;
    cfg.rpn.mid_channels = 8;
    cfg.roi_head.reduce_channels = 4;
    cfg.roi_head.fc_width = 16;
    cfg
}
