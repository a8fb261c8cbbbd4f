//! model.toml: parsed and validated (every size bounded).
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_model::config::ModelConfig;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(cfg) = ModelConfig::from_toml_str(text) {
            let _ = cfg.feature_channels();
            let _ = cfg.to_toml_string();
        }
    }
});
