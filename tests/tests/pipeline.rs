//! The real services as separate processes over real iceoryx2 shared memory: each test has its
//! own prefix and temp dir, waits on events with a watchdog deadline, never on fixed sleeps.

use std::time::Duration;

use sketchgrasp_e2e::{model_args, Services, TINY};
use sketchgrasp_ipc_types::{names, GraspOutcome};
use sketchgrasp_service_runtime::{remove_run_leftovers, run_leftovers, Flow, Runtime, Wake};

const NODE: &str = env!("CARGO_BIN_EXE_sketchgrasp-e2e-node");
/// Watchdog: a test fails when no outcome arrives for this long.
const WATCHDOG: Duration = Duration::from_secs(120);

#[test]
fn frames_flow_the_query_switches_and_shutdown_leaves_nothing() {
    flow("flow", model_args(), 1);
}

/// The same graph with the model's mirrored view: Fc carries two maps per sample, still read in
/// place by the detector.
#[test]
fn with_the_mirrored_view_two_maps_per_frame_flow_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny-mirror.toml");
    let tiny = std::fs::read_to_string(TINY).unwrap();
    std::fs::write(&config, format!("{tiny}\n[inference]\nmirror = true\n")).unwrap();
    let model = ["--random-weights", "7", "--model-config"]
        .map(String::from)
        .into_iter()
        .chain([config.display().to_string()])
        .collect();
    flow("mirror", model, 2);
}

/// Camera (frames twice the model's input), encoders, detector and executor as processes; two
/// queries of three frames each; checks the views per frame, the outcomes, the frame sizes,
/// zero-copy and shutdown.
fn flow(tag: &str, model: Vec<String>, views: usize) {
    let prefix = format!("sge2e_{tag}_{}_", std::process::id());
    let rt = Runtime::new(&prefix, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let mut g = Services::new(NODE, &prefix);
    let model: Vec<&str> = model.iter().map(String::as_str).collect();
    // Frames at twice the tiny model's 160×128 input: the image encoder resizes them, and the
    // grasps come back in the frame's pixels.
    g.spawn(
        "camera",
        &["--width", "320", "--height", "256", "--lockstep"],
    );
    g.spawn("sketch-encoder", &model);
    let mut ie = model.clone();
    ie.extend(["--max-width", "160", "--max-height", "128"]);
    g.spawn("image-encoder", &ie);
    g.spawn("grasp-detector", &model);
    g.spawn("grasp-executor", &[]);
    // The loop starts once every stage has its ports (its "ready" line), so frame 0 is not
    // published into a half-built graph.
    let ready = g.wait_lines(" ready", 5, WATCHDOG);
    let per_frame = format!("{views} view(s) per frame");
    let with_views: Vec<&String> = ready.iter().filter(|l| l.contains("view(s)")).collect();
    assert_eq!(with_views.len(), 2, "{ready:?}");
    assert!(
        with_views.iter().all(|l| l.contains(&per_frame)),
        "{ready:?}"
    );
    // Frames 0..3 for the banana, 3..6 for the cup.
    g.spawn(
        "sketch-source",
        &[
            "--sketch",
            "builtin:banana",
            "--sketch",
            "builtin:cup",
            "--every",
            "3",
            "--lockstep",
            "--frames",
            "6",
        ],
    );
    let mut seen = std::collections::BTreeMap::new();
    let (mut sizes, mut grasp_centres) = (Vec::new(), Vec::new());
    let mut timed_out = false;
    rt.run(&[outcomes.wait_with_deadline(WATCHDOG)], None, |w| {
        match w {
            Wake::Input(_) => {
                while let Ok(Some(s)) = outcomes.subscriber.receive() {
                    let h = s.user_header();
                    seen.insert(h.seq, (h.category.as_str().to_string(), h.query_id));
                    sizes.push((
                        h.frame.width,
                        h.frame.height,
                        h.tensor.width,
                        h.tensor.height,
                    ));
                    if s.payload().has_grasp == 1 {
                        let g = s.payload().grasp;
                        grasp_centres.push((g.x, g.y));
                    }
                }
            }
            Wake::Deadline(_) => {
                timed_out = true;
                return Flow::Stop;
            }
            _ => {}
        }
        if seen.len() >= 6 {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })
    .unwrap();
    assert!(!timed_out, "watchdog: outcomes so far {seen:?}");
    let cats: Vec<&str> = (0..6).map(|s| seen[&s].0.as_str()).collect();
    assert_eq!(cats, ["banana", "banana", "banana", "cup", "cup", "cup"]);
    assert!(seen[&0].1 < seen[&5].1, "the switch gives a new query id");
    // Every frame stayed 320×256 while the network ran at 160×128 (Fc 10×8 at stride 16).
    assert!(sizes.iter().all(|&s| s == (320, 256, 10, 8)), "{sizes:?}");
    // The executed grasps lie in the 320×256 frame.
    assert!(!grasp_centres.is_empty());
    assert!(
        grasp_centres
            .iter()
            .all(|&(x, y)| (0.0..=320.0).contains(&x) && (0.0..=256.0).contains(&y)),
        "{grasp_centres:?}"
    );

    let outputs = g.shutdown();
    for (name, _, ok) in &outputs {
        assert!(ok, "{name} did not exit cleanly on SIGINT");
    }
    // Zero-copy proof: every map the detector used was read inside this run's /dev/shm file.
    let det = &outputs
        .iter()
        .find(|(n, _, _)| n == "grasp-detector")
        .unwrap()
        .1;
    let stats = det
        .lines()
        .find(|l| l.contains("in_place="))
        .expect("detector stats");
    let field = |k: &str| -> u64 {
        stats
            .split_whitespace()
            .find_map(|f| f.strip_prefix(k))
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(field("in_place=") >= 6, "{stats}");
    assert_eq!(field("copied="), 0, "{stats}");
    drop(outcomes);
    drop(rt);
    remove_run_leftovers(&prefix).unwrap();
    assert_eq!(run_leftovers(&prefix), Vec::<std::path::PathBuf>::new());
}

/// An image encoder whose model runs the mirrored view beside a detector whose model does not:
/// the detector names the mismatch per map, skips it and keeps running.
#[test]
fn a_detector_given_two_views_where_its_model_has_one_skips_the_map_by_name() {
    let prefix = format!("sge2e_views_{}_", std::process::id());
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny-mirror.toml");
    let tiny = std::fs::read_to_string(TINY).unwrap();
    std::fs::write(&config, format!("{tiny}\n[inference]\nmirror = true\n")).unwrap();
    let config = config.display().to_string();
    let mirrored = ["--random-weights", "7", "--model-config", config.as_str()];
    let plain = model_args();
    let plain: Vec<&str> = plain.iter().map(String::as_str).collect();
    let mut g = Services::new(NODE, &prefix);
    g.spawn(
        "camera",
        &["--width", "160", "--height", "128", "--fps", "20"],
    );
    g.spawn("sketch-encoder", &plain);
    g.spawn("image-encoder", &mirrored);
    g.spawn("grasp-detector", &plain);
    g.wait_lines(" ready", 3, WATCHDOG);
    g.spawn("sketch-source", &["--sketch", "builtin:banana"]);
    let skipped = g.wait_lines("map skipped", 2, WATCHDOG);
    assert!(
        skipped
            .iter()
            .all(|l| l.contains("1 view(s)") && l.contains("inference.mirror")),
        "{skipped:?}"
    );
    for (name, _, ok) in g.shutdown() {
        assert!(ok, "{name} did not exit cleanly on SIGINT");
    }
    remove_run_leftovers(&prefix).unwrap();
}
