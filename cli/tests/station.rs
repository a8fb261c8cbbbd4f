//! `sketchgrasp station`, end to end on the tiny fixture model with random weights: the API's
//! refusals (token, Origin, body size, bad sketches), a Foxglove-protocol client, and a real
//! headless Chromium that draws a banana on the page and sees grasps come back. Each test stops
//! its station with SIGINT and checks that nothing of the run is left in shared memory.

mod station_support;

use std::time::{Duration, Instant};

use serde_json::Value;
use sketchgrasp_ipc_types::{names, SketchQuery};
use sketchgrasp_service_runtime::{Flow, Input, Runtime, Wake};
use station_support::{http, Browser, Station};
use tungstenite::client::ClientRequestBuilder;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::Message;

const QUERY: &[u8] = br#"{"word": "banana", "strokes": [[[10, 80], [60, 120], [120, 125], [170, 90]], [[170, 90], [150, 70]]]}"#;

fn ws_request(url: &str) -> ClientRequestBuilder {
    ClientRequestBuilder::new(url.parse().expect("a ws URI"))
}

/// The handshake's HTTP status when the server refuses it (0 when it accepted).
fn ws_refusal(req: ClientRequestBuilder) -> u16 {
    match tungstenite::connect(req) {
        Ok(_) => 0,
        Err(tungstenite::Error::Http(r)) => r.status().as_u16(),
        Err(e) => panic!("the WebSocket handshake failed without a status: {e}"),
    }
}

fn set_timeout(ws: &mut tungstenite::WebSocket<MaybeTlsStream<std::net::TcpStream>>) {
    if let MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    }
}

#[test]
fn the_api_refuses_what_it_must_and_foxglove_streams() {
    let fox_port = station_support::free_port();
    let station = Station::start(&["--foxglove-port", &fox_port.to_string()]);
    let port = station.port;

    // No token, a wrong token: 401 on the API and on the page.
    assert_eq!(http(port, "GET", "/api/state", &[], b"").0, 401);
    assert_eq!(http(port, "GET", "/api/state?token=nope", &[], b"").0, 401);
    assert_eq!(http(port, "GET", "/", &[], b"").0, 401);
    assert_eq!(
        http(
            port,
            "POST",
            "/api/sketch",
            &[("X-Station-Token", "x")],
            QUERY
        )
        .0,
        401
    );
    let (status, page) = station.get("/");
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&page).contains("<canvas id=\"pad\""));

    // A valid sketch becomes query 1 and is answered with grasps.
    let (status, v) = station.post_sketch(QUERY);
    assert_eq!((status, v["query_id"].as_u64()), (200, Some(1)), "{v}");
    let answered =
        |s: &Value| s["frame"]["query_id"] == 1 && !s["grasps"].as_array().unwrap().is_empty();
    let s = station.wait_state("grasps for query 1", Duration::from_secs(60), answered);
    assert_eq!(s["query"]["category"], "banana");
    assert_eq!(s["query"]["strokes"].as_array().unwrap().len(), 2);
    let g = &s["grasps"][0];
    for k in ["x", "y", "w", "h", "theta_deg", "score"] {
        assert!(g[k].is_number(), "grasp field {k}: {g}");
    }

    // Oversized body: 413; bad sketches: 400 naming the problem; the old query stays.
    let big = vec![b' '; 2 << 20];
    let (status, v) = station.post_sketch(&big);
    assert_eq!(status, 413, "{v}");
    for (body, says) in [
        (&b"{"[..], "not JSON"),
        (br#"{"strokes": []}"#, "empty"),
        (br#"{"strokes": [[[1, "y"]]]}"#, "stroke 0, point 0"),
        (br#"{"drawing": 3}"#, "drawing"),
    ] {
        let (status, v) = station.post_sketch(body);
        assert_eq!(status, 400, "{v}");
        let msg = v["error"].as_str().unwrap_or_default();
        assert!(msg.contains(says), "{msg:?} should name {says:?}");
    }
    let seq = s["frame"]["seq"].as_u64().unwrap();
    let later = station.wait_state("newer grasps for query 1", Duration::from_secs(60), |s| {
        answered(s) && s["frame"]["seq"].as_u64().unwrap() > seq
    });
    assert_eq!(later["query"]["id"], 1, "the query is unchanged");

    // The frame as JPEG, grasps drawn in.
    let (status, jpeg) = station.get("/api/frame.jpg");
    assert_eq!(status, 200);
    let img = image::load_from_memory(&jpeg).expect("a JPEG");
    assert_eq!((img.width(), img.height()), (160, 128));

    // The live WebSocket: token and Origin checked; a good client gets state and a frame.
    let live = format!("ws://127.0.0.1:{port}/api/live");
    let with_token = format!("{live}?token={}", station.token);
    assert_eq!(ws_refusal(ws_request(&live)), 401);
    let evil = ws_request(&with_token).with_header("Origin", "http://evil.example");
    assert_eq!(ws_refusal(evil), 403);
    let own = ws_request(&with_token).with_header("Origin", format!("http://127.0.0.1:{port}"));
    let (mut ws, _) = tungstenite::connect(own).expect("the page's own origin is accepted");
    set_timeout(&mut ws);
    let (mut text, mut binary) = (None, None);
    while text.is_none() || binary.is_none() {
        match ws.read().expect("a live message") {
            Message::Text(t) => text = Some(serde_json::from_str::<Value>(&t).unwrap()),
            Message::Binary(b) => binary = Some(b),
            _ => {}
        }
    }
    assert_eq!(text.unwrap()["type"], "state");
    assert_eq!(&binary.unwrap()[..2], &[0xff, 0xd8], "a JPEG frame");
    // A client that never reads and one that leaves mid-stream do not stop the frames.
    let stalled = tungstenite::connect(ws_request(&with_token)).expect("connect");
    drop(ws);
    let frames = station.state()["frames_seen"].as_u64().unwrap();
    station.wait_state("frames still flowing", Duration::from_secs(20), |s| {
        s["frames_seen"].as_u64().unwrap() >= frames + 10
    });
    drop(stalled);

    foxglove_client_sees_the_streams(fox_port);
    station.stop();
}

/// Subprotocol `foxglove.sdk.v1`: server info, the advertised channels, one image message.
fn foxglove_client_sees_the_streams(port: u16) {
    let req = ws_request(&format!("ws://127.0.0.1:{port}")).with_sub_protocol("foxglove.sdk.v1");
    let (mut ws, resp) = tungstenite::connect(req).expect("Foxglove server");
    assert_eq!(
        resp.headers()
            .get("sec-websocket-protocol")
            .map(|v| v.as_bytes()),
        Some(&b"foxglove.sdk.v1"[..])
    );
    set_timeout(&mut ws);
    let mut info = None;
    let mut channels: Vec<Value> = Vec::new();
    let end = Instant::now() + Duration::from_secs(20);
    while info.is_none() || !channels.iter().any(|c| c["topic"] == "/camera/image") {
        assert!(
            Instant::now() < end,
            "no server info and image channel in 20 s"
        );
        let m = ws
            .read()
            .unwrap_or_else(|e| panic!("{e}; so far: {info:?} {channels:?}"));
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            eprintln!("foxglove: {}", v["op"]);
            match v["op"].as_str() {
                Some("serverInfo") => info = Some(v),
                Some("advertise") => channels.extend(v["channels"].as_array().unwrap().clone()),
                _ => {}
            }
        }
    }
    let topics: Vec<&str> = channels
        .iter()
        .filter_map(|c| c["topic"].as_str())
        .collect();
    for t in [
        "/camera/image",
        "/grasp/detections",
        "/sketch/query",
        "/grasp/outcome",
        "/station/latency",
    ] {
        assert!(topics.contains(&t), "{t} not advertised: {topics:?}");
    }
    let image = channels
        .iter()
        .find(|c| c["topic"] == "/camera/image")
        .unwrap();
    assert_eq!(image["schemaName"], "foxglove.CompressedImage");
    let sub = serde_json::json!({"op": "subscribe",
        "subscriptions": [{"id": 7, "channelId": image["id"]}]});
    ws.send(Message::text(sub.to_string())).unwrap();
    loop {
        assert!(
            Instant::now() < end + Duration::from_secs(20),
            "no image message"
        );
        if let Message::Binary(b) = ws.read().expect("a message") {
            // opcode 1 (message data), u32 subscription id, u64 log time, then the protobuf.
            if b.first() == Some(&1) && b.len() > 13 && b[1..5] == 7u32.to_le_bytes() {
                let payload = &b[13..];
                assert!(
                    payload.windows(3).any(|w| w == [0xff, 0xd8, 0xff]),
                    "JPEG inside"
                );
                assert!(payload.windows(4).any(|w| w == b"jpeg"), "format \"jpeg\"");
                break;
            }
        }
    }
    let _ = ws.close(None);
}

/// Waits until `sketch/query` carries a query with `strokes` strokes; its id.
fn wait_for_query(
    rt: &Runtime,
    input: &Input<SketchQuery>,
    strokes: u32,
    timeout: Duration,
) -> u64 {
    let end = Instant::now() + timeout;
    let mut found = 0;
    rt.run(
        &[input.wait_with_deadline(Duration::from_millis(500))],
        None,
        |wake| {
            if let Wake::Input(_) = wake {
                while let Ok(Some(s)) = input.subscriber.receive() {
                    let q = s.payload();
                    if q.stroke_count == strokes && q.query_id > 0 {
                        found = q.query_id;
                    }
                }
            }
            if found > 0 || Instant::now() > end {
                Flow::Stop
            } else {
                Flow::Continue
            }
        },
    )
    .expect("the WaitSet");
    assert!(
        found > 0,
        "no {strokes}-stroke query on sketch/query in {timeout:?}"
    );
    found
}

/// A crescent with a stem, as offsets from the pad's centre (CSS pixels, y down).
fn banana() -> Vec<Vec<[i64; 2]>> {
    let arc = |r: f64, from: f64, to: f64, n: usize| -> Vec<[i64; 2]> {
        (0..=n)
            .map(|i| {
                let a = (from + (to - from) * i as f64 / n as f64).to_radians();
                [
                    (r * a.cos()).round() as i64,
                    (-60.0 + r * a.sin()).round() as i64,
                ]
            })
            .collect()
    };
    let mut body = arc(150.0, 160.0, 20.0, 24);
    body.extend(arc(105.0, 25.0, 155.0, 20));
    body.push(body[0]);
    let stem = vec![[-141, -9], [-150, -25], [-158, -40]];
    vec![body, stem]
}

#[test]
fn a_browser_draws_a_banana_and_sees_grasps() {
    let station = Station::start(&["--foxglove-port", "0"]);
    let browser = Browser::start();
    browser.goto(&station.url);
    let end = Instant::now() + Duration::from_secs(60);
    while browser.eval("return window.station.images") == 0 {
        assert!(
            Instant::now() < end,
            "the page showed no camera frame in 60 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let rt = Runtime::new(&station.prefix, "browser-test").expect("a node on the run");
    // Subscribed before the query is sent: the publisher connects it at its next send.
    let input = rt
        .input::<SketchQuery>(names::SKETCH_QUERY)
        .expect("subscribe");
    browser.draw("#pad", &banana());
    let drawn = browser.eval("return strokes.length");
    assert_eq!(drawn, 2, "the page recorded both strokes");
    let sent = Instant::now();
    browser.click("#send");
    let id = wait_for_query(&rt, &input, 2, Duration::from_secs(20));
    // The page says so once its POST is answered.
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        let status = browser.eval("return document.getElementById('message').textContent");
        if status
            .as_str()
            .unwrap_or_default()
            .contains(&format!("query {id}"))
        {
            break;
        }
        assert!(Instant::now() < end, "the page's message: {status}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let end = Instant::now() + Duration::from_secs(60);
    let shown = loop {
        let s = browser.eval("return window.station");
        if s["viewQuery"] == id && s["overlays"].as_u64().unwrap_or(0) > 0 {
            break s;
        }
        assert!(
            Instant::now() < end,
            "no grasp overlay for query {id} in 60 s: {s}"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    eprintln!(
        "query {id}: grasps drawn {:.0} ms after send (page: {} ms); {shown}",
        sent.elapsed().as_secs_f64() * 1e3,
        shown["firstGraspMs"]
    );
    let png = browser.screenshot();
    let path = concat!(env!("CARGO_TARGET_TMPDIR"), "/station-browser.png");
    std::fs::write(path, &png).expect("save the screenshot");
    let img = image::load_from_memory(&png).expect("a PNG").to_rgb8();
    // Not blank: many colours (the camera image) and dark ink on the pad.
    let mut colours = std::collections::BTreeSet::new();
    let mut dark = 0usize;
    for p in img.pixels() {
        colours.insert([p[0] >> 3, p[1] >> 3, p[2] >> 3]);
        dark += usize::from(p[0] < 40 && p[1] < 40 && p[2] < 40);
    }
    assert!(colours.len() > 200, "{} colours in {path}", colours.len());
    assert!(dark > 500, "{dark} dark pixels in {path}");
    drop(browser);
    drop(input);
    drop(rt);
    station.stop();
}
