//! What a browser (or anyone on the network) sends the station: a request head, its token, and a
//! `POST /api/sketch` body checked into a sketch query.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_station::{http, sketch_input};

fuzz_target!(|data: &[u8]| {
    let (head, body) = match data.windows(4).position(|w| w == b"\r\n\r\n") {
        Some(i) => (&data[..i], &data[i + 4..]),
        None => (data, &[][..]),
    };
    if let Ok(req) = http::parse_head(head, body.to_vec()) {
        for (_, value) in &req.headers {
            let _ = http::token_matches(value, "a-token");
        }
    }
    if let Ok(sketch) = sketch_input::parse(body) {
        let _ = sketch.to_query(1);
    }
});
