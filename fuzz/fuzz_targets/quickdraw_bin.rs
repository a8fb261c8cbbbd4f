//! QuickDraw `.bin` records.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_sketch::formats::parse_bin;
use sketchgrasp_sketch::{preprocess, PreprocessConfig};

fuzz_target!(|data: &[u8]| {
    let file = parse_bin(data);
    for s in file.sketches.iter().take(4) {
        let _ = preprocess(s, &PreprocessConfig::default());
    }
});
