//! The GStreamer camera (`--source gst`, cargo feature `gstreamer`) as a real process in the
//! graph: a `videotestsrc` pipeline and a video file written by GStreamer in the test each feed
//! frames at the configured size and rate, detections come back from the real encoders and
//! detector; the file's end of stream is logged and the pipeline restarted; a bad pipeline and an
//! unknown element fail at start with GStreamer's reason.
#![cfg(feature = "gstreamer")]

use std::process::Command;
use std::time::{Duration, Instant};

use sketchgrasp_e2e::{model_args, Scratch, Services, HEIGHT, WIDTH};
use sketchgrasp_ipc_types::{frame_source, names, split_frame, GraspDetections, Stage};
use sketchgrasp_service_runtime::{remove_run_leftovers, Flow, Runtime, Wake};

const NODE: &str = env!("CARGO_BIN_EXE_sketchgrasp-e2e-node");
const WATCHDOG: Duration = Duration::from_secs(120);

/// What the test saw of one frame.
struct Seen {
    at: Instant,
    seq: u64,
    width: u32,
    height: u32,
    source: u32,
    has_depth: u32,
    /// The depth at the centre pixel, millimetres.
    centre_depth_mm: u16,
}

/// Camera frames and detections received for `window`, after the first frame.
fn watch(prefix: &str, window: Duration) -> (Vec<Seen>, Vec<(u64, u64)>) {
    let rt = Runtime::new(prefix, "test").unwrap();
    let frames = rt.slice_input::<u8>(names::CAMERA_FRAME).unwrap();
    let detections = rt
        .input::<GraspDetections>(names::GRASP_DETECTIONS)
        .unwrap();
    let (mut seen, mut detected) = (Vec::new(), Vec::new());
    let start = Instant::now();
    let mut end: Option<Instant> = None;
    rt.run(
        &[frames.wait(), detections.wait()],
        Some(Duration::from_millis(20)),
        |w| {
            if let Wake::Input(_) = w {
                while let Ok(Some(s)) = frames.subscriber.receive() {
                    let h = s.user_header();
                    let (w, ht) = (h.frame.width as usize, h.frame.height as usize);
                    let (_, depth) = split_frame(s.payload(), w, ht).unwrap();
                    seen.push(Seen {
                        at: Instant::now(),
                        seq: h.seq,
                        width: h.frame.width,
                        height: h.frame.height,
                        source: h.frame.source,
                        has_depth: h.frame.has_depth,
                        centre_depth_mm: depth[(ht / 2) * w + w / 2],
                    });
                    end.get_or_insert_with(|| Instant::now() + window);
                }
                while let Ok(Some(s)) = detections.subscriber.receive() {
                    let h = s.user_header();
                    let (camera, encoder) = (h.stamp(Stage::Camera), h.stamp(Stage::ImageEncoder));
                    detected.push((
                        h.seq,
                        encoder.received_ns.saturating_sub(camera.received_ns),
                    ));
                }
            }
            let now = Instant::now();
            assert!(now - start < WATCHDOG, "watchdog: no camera frame");
            if end.is_some_and(|e| now >= e) {
                Flow::Stop
            } else {
                Flow::Continue
            }
        },
    )
    .unwrap();
    (seen, detected)
}

/// The camera, both encoders, the detector and a sketch source (one query) on `pipeline`.
fn graph(prefix: &str, pipeline: &str, fps: &str) -> Services {
    graph_at(prefix, &["--pipeline", pipeline], fps, (WIDTH, HEIGHT))
}

/// [`graph`] with the camera's pipeline arguments and frame size given.
fn graph_at(prefix: &str, pipelines: &[&str], fps: &str, (w, h): (u32, u32)) -> Services {
    let (w, h) = (w.to_string(), h.to_string());
    let model: Vec<String> = model_args();
    let model: Vec<&str> = model.iter().map(String::as_str).collect();
    let mut s = Services::new(NODE, prefix);
    s.spawn("sketch-encoder", &model);
    s.spawn(
        "image-encoder",
        &[model.clone(), vec!["--max-width", &w, "--max-height", &h]].concat(),
    );
    s.spawn("grasp-detector", &model);
    s.wait_lines(" ready", 3, WATCHDOG);
    s.spawn("sketch-source", &["--sketch", "builtin:banana"]);
    let size = ["--width", &w, "--height", &h, "--fps", fps];
    s.spawn(
        "camera",
        &[&["--source", "gst"], pipelines, &size[..]].concat(),
    );
    s
}

#[test]
fn a_videotestsrc_camera_feeds_the_graph_at_its_size_and_rate() {
    let prefix = format!("sge2e_gst_{}_", std::process::id());
    let services = graph(&prefix, "videotestsrc is-live=true pattern=ball", "10");
    let (seen, detected) = watch(&prefix, Duration::from_secs(4));
    let lines: Vec<String> = services.lines.try_iter().collect();
    drop(services);
    let _ = remove_run_leftovers(&prefix);

    assert!(seen.iter().all(|f| (f.width, f.height) == (WIDTH, HEIGHT)));
    assert!(seen.iter().all(|f| f.source == frame_source::GSTREAMER));
    assert!(seen
        .iter()
        .all(|f| f.has_depth == 0 && f.centre_depth_mm == 0));
    assert!(
        seen.windows(2).all(|p| p[1].seq == p[0].seq + 1),
        "seqs in order"
    );
    // videotestsrc runs at 30 fps; the camera keeps at most 10 a second.
    let span = seen.last().unwrap().at - seen[0].at;
    let rate = (seen.len() - 1) as f64 / span.as_secs_f64();
    assert!((7.0..=11.0).contains(&rate), "{rate:.1} Hz\n{lines:?}");
    // The network answers the camera's frames.
    assert!(detected.len() >= 10, "{} detections", detected.len());
}

/// The figure in docs/cameras.md, not a check: from a frame's arrival at the appsink to the
/// image encoder's receive, p50 and p90, at 640×480 and 1280×720 (`cargo test --release -p
/// sketchgrasp-e2e --features gstreamer --test gst_camera -- --ignored --nocapture`).
#[test]
#[ignore]
fn appsink_to_image_encoder_latency() {
    for (w, h) in [(640, 480), (1280, 720)] {
        let prefix = format!("sge2e_gstlat_{w}_{}_", std::process::id());
        let pipeline = ["--pipeline", "videotestsrc is-live=true pattern=ball"];
        let services = graph_at(&prefix, &pipeline, "10", (w, h));
        let (seen, detected) = watch(&prefix, Duration::from_secs(6));
        drop(services);
        let _ = remove_run_leftovers(&prefix);
        let mut hop: Vec<u64> = detected.iter().map(|d| d.1).collect();
        hop.sort_unstable();
        let ms = |q: f64| hop[((hop.len() - 1) as f64 * q) as usize] as f64 / 1e6;
        println!(
            "{w}x{h}: {} frames, {} detections; appsink → image encoder p50 {:.2} ms, p90 {:.2} ms",
            seen.len(),
            detected.len(),
            ms(0.5),
            ms(0.9)
        );
    }
}

#[test]
fn a_video_file_plays_and_its_end_of_stream_is_retried() {
    let prefix = format!("sge2e_gstfile_{}_", std::process::id());
    let dir = Scratch::new("sketchgrasp-e2e-gst-");
    let clip = dir.0.join("clip.avi");
    // 20 frames at 20 fps: one second of video, then end of stream.
    let made = Command::new("gst-launch-1.0")
        .args([
            "-q",
            "videotestsrc",
            "num-buffers=20",
            "!",
            "video/x-raw,width=320,height=240,framerate=20/1",
            "!",
            "jpegenc",
            "!",
            "avimux",
            "!",
            "filesink",
            &format!("location={}", clip.display()),
        ])
        .status()
        .expect("gst-launch-1.0 (scripts/setup.sh installs gstreamer1.0-tools)");
    assert!(made.success());
    let pipeline = format!("filesrc location={} ! decodebin", clip.display());
    let services = graph(&prefix, &pipeline, "30");
    // More than the clip: the first pass, the end of stream, the restart after 0.5 s, more frames.
    let (seen, detected) = watch(&prefix, Duration::from_secs(3));
    let lines: Vec<String> = services.lines.try_iter().collect();
    drop(services);
    let _ = remove_run_leftovers(&prefix);

    assert!(
        lines
            .iter()
            .any(|l| l.contains("end of stream after 20 frames")),
        "{lines:?}"
    );
    assert!(
        lines.iter().any(|l| l.contains("pipeline restarted")),
        "{lines:?}"
    );
    assert!(
        seen.len() > 25,
        "{} frames: the file played again",
        seen.len()
    );
    assert!(seen.iter().all(|f| (f.width, f.height) == (WIDTH, HEIGHT)));
    assert!(!detected.is_empty());
}

/// A depth stream beside the colour one: every frame carries its newest depth image.
#[test]
fn a_depth_pipeline_gives_the_frames_their_depth() {
    let prefix = format!("sge2e_gstdepth_{}_", std::process::id());
    let pipelines = [
        "--pipeline",
        "videotestsrc is-live=true pattern=ball",
        "--depth-pipeline",
        // 16-bit grey as a depth camera gives it: passed through, not converted.
        "videotestsrc is-live=true pattern=white ! video/x-raw,format=GRAY16_LE",
    ];
    let services = graph_at(&prefix, &pipelines, "10", (WIDTH, HEIGHT));
    let (seen, detected) = watch(&prefix, Duration::from_secs(2));
    drop(services);
    let _ = remove_run_leftovers(&prefix);
    assert!(seen.len() >= 10, "{} frames", seen.len());
    // videotestsrc paints white as luma 235 (limited range): 0xEBEB in GRAY16_LE, as
    // `gst-launch-1.0 videotestsrc num-buffers=1 pattern=white ! video/x-raw,format=GRAY16_LE !
    // filesink` writes it. The camera publishes it unchanged.
    assert!(
        seen.iter()
            .all(|f| f.has_depth == 1 && f.centre_depth_mm == 0xEBEB),
        "{:?}",
        seen.iter().map(|f| f.centre_depth_mm).collect::<Vec<_>>()
    );
    assert!(!detected.is_empty());
}

/// The camera alone with `pipeline`: its exit status and stderr.
fn camera_alone(pipeline: &str) -> (bool, String) {
    let prefix = format!("sge2e_gstbad_{}_", std::process::id());
    let out = Command::new(NODE)
        .args([
            "camera",
            "--prefix",
            &prefix,
            "--source",
            "gst",
            "--pipeline",
            pipeline,
        ])
        .args(["--first-frame-timeout-s", "5"])
        .output()
        .unwrap();
    let _ = remove_run_leftovers(&prefix);
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_pipelines_fail_at_start_with_the_reason() {
    let (ok, err) = camera_alone("videotestsrc ! nosuchelement");
    assert!(!ok && err.contains("no element \"nosuchelement\""), "{err}");
    let (ok, err) = camera_alone("videotestsrc ! ! x");
    assert!(!ok && err.contains("does not parse"), "{err}");
    // Encoded video without a decoder: it cannot be converted to RGB.
    let (ok, err) = camera_alone("videotestsrc ! jpegenc");
    assert!(!ok && err.contains("could not link"), "{err}");
    // A device that is not there.
    let (ok, err) = camera_alone("v4l2src device=/dev/video-missing");
    assert!(!ok && err.contains("/dev/video-missing"), "{err}");
    // A pipeline that ends before its first frame.
    let (ok, err) = camera_alone("videotestsrc num-buffers=0");
    assert!(!ok && err.contains("ended before its first frame"), "{err}");
}
