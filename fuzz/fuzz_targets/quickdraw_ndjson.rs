//! QuickDraw ndjson (raw and simplified), and every sketch that parses is validated and run
//! through the encoder's preprocessing (RDP, stroke graph).
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_sketch::formats::parse_bytes;
use sketchgrasp_sketch::{preprocess, Format, PreprocessConfig};

fuzz_target!(|data: &[u8]| {
    for format in [
        Format::QuickDrawRaw,
        Format::QuickDrawSimplified,
        Format::Auto,
    ] {
        let file = parse_bytes(data, format);
        for s in file.sketches.iter().take(4) {
            let _ = preprocess(s, &PreprocessConfig::default());
        }
    }
});
