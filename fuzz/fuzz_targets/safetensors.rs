//! A safetensors weights file: parsed, each tensor taken at its own shape.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_model::Weights;

fuzz_target!(|data: &[u8]| {
    if let Ok(mut w) = Weights::from_bytes(data, "fuzz.safetensors") {
        let tensors: Vec<(String, Vec<usize>)> = w
            .names()
            .filter_map(|n| Some((n.to_string(), w.shape(n)?.to_vec())))
            .collect();
        for (name, shape) in tensors {
            let _ = w.take(&name, &shape);
        }
        let _ = w.finish();
    }
});
