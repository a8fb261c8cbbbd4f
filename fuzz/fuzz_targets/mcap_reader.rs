//! The MCAP reader: open (health, damage), info, and every message, on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_recording::reader::{ReadOptions, Recording};

fuzz_target!(|data: &[u8]| {
    // The reader works on files: one per fuzzing process, rewritten for every input.
    thread_local! {
        static PATH: std::path::PathBuf = std::env::temp_dir()
            .join(format!("sketchgrasp-fuzz-mcap-{}.mcap", std::process::id()));
    }
    PATH.with(|path| {
        std::fs::write(path, data).expect("write the input");
        if let Ok(rec) = Recording::open_with(path, ReadOptions { any_profile: true }) {
            let _ = rec.info().to_string();
            if let Ok(messages) = rec.messages() {
                for m in messages.take(10_000).flatten() {
                    use sketchgrasp_recording::schemas as s;
                    let _ = s::decode_query(&m.data);
                    let _ = s::decode_detections(&m.data);
                    let _ = s::decode_outcome(&m.data);
                    let _ = s::decode_tensor(&m.channel.topic, &m.data);
                }
            }
        }
    });
});
