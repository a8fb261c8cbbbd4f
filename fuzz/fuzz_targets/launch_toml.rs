//! A launch graph file: parsed and validated (nothing is started).
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_launch::{Plan, PlanContext};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let ctx = PlanContext {
            origin: "fuzz.toml".into(),
            graph_dir: std::env::temp_dir(),
            launcher_dir: None,
            path: Some("/nonexistent".into()),
        };
        if let Err(e) = Plan::parse(text, &ctx) {
            let _ = e.to_string();
        }
    }
});
