//! Our stroke JSON.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_sketch::formats::parse_bytes;
use sketchgrasp_sketch::{preprocess, Format, PreprocessConfig};

fuzz_target!(|data: &[u8]| {
    let file = parse_bytes(data, Format::StrokeJson);
    for s in file.sketches.iter().take(4) {
        let _ = preprocess(s, &PreprocessConfig::default());
    }
});
