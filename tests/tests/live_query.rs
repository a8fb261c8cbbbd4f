//! Live query switching end to end: the sketch source watches a sketch file (`--watch`);
//! overwriting it with a sketch of another category switches the target while the graph runs
//! (a new query id reaches the outcomes), and a file that does not load keeps the old query.

use std::time::Duration;

use sketchgrasp_e2e::{launch_pipeline, wait_outcomes, Net, Scratch};
use sketchgrasp_ipc_types::{names, GraspOutcome};
use sketchgrasp_service_runtime::{remove_run_leftovers, run_leftovers, Runtime};

const NODE: &str = env!("CARGO_BIN_EXE_sketchgrasp-e2e-node");
/// Watchdog: the test fails when an awaited line or outcome does not come for this long.
const WATCHDOG: Duration = Duration::from_secs(120);

/// A stroke-JSON sketch: one closed loop of `n` points (a rough outline is all the plumbing
/// needs; the random-weight network does not judge it).
fn sketch(word: &str, n: usize, rx: f32, ry: f32) -> String {
    let pts: Vec<String> = (0..=n)
        .map(|i| {
            let a = i as f32 / n as f32 * std::f32::consts::TAU;
            format!("[{:.1}, {:.1}]", 128.0 + rx * a.cos(), 128.0 + ry * a.sin())
        })
        .collect();
    format!(
        "{{\"word\": \"{word}\", \"strokes\": [[{}]]}}\n",
        pts.join(", ")
    )
}

#[test]
fn overwriting_the_watched_sketch_switches_the_query_while_running() {
    let prefix = format!("sge2e_live_{}_", std::process::id());
    let dir = Scratch::new("sketchgrasp-e2e-live-");
    let target = dir.0.join("target.json");
    std::fs::write(&target, sketch("banana", 24, 100.0, 30.0)).unwrap();
    let rt = Runtime::new(&prefix, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let source = [
        "--watch",
        target.to_str().unwrap(),
        "--watch-interval-ms",
        "100",
        "--lockstep",
        "--frame-timeout-ms",
        "2000",
    ];
    let mut launched = launch_pipeline(&Net::tiny(), NODE, &dir.0, &prefix, &source, true, false);
    // The next two outcomes are for query 1, the banana.
    let next_two_are_banana = |what: &str| {
        let mut got = Vec::new();
        wait_outcomes(&rt, &outcomes, WATCHDOG, |h| {
            got.push((h.category.as_str().to_string(), h.query_id));
            got.len() >= 2
        })
        .unwrap();
        assert!(
            got.iter().all(|f| *f == ("banana".to_string(), 1)),
            "{what}: {got:?}"
        );
    };

    next_two_are_banana("first");

    // A version that does not load: reported, and the banana query stays.
    std::fs::write(&target, "{\"word\": \"cup\", \"strokes\": 7}\n").unwrap();
    launched.wait_line(WATCHDOG, |l| {
        l.contains("[sketch-source]") && l.contains("keeping query 1 \"banana\"")
    });
    next_two_are_banana("kept");

    std::fs::write(&target, sketch("cup", 16, 40.0, 60.0)).unwrap();
    launched.wait_line(WATCHDOG, |l| {
        l.contains("[sketch-source]") && l.contains("query 2: \"cup\"")
    });
    // Frames already in flight still carry the banana; after the first cup, only cups.
    let mut switched = Vec::new();
    wait_outcomes(&rt, &outcomes, WATCHDOG, |h| {
        let c = h.category.as_str();
        if c == "cup" || !switched.is_empty() {
            switched.push((h.seq, c.to_string(), h.query_id));
        }
        switched.len() >= 3
    })
    .unwrap();
    for (_, c, q) in &switched {
        assert_eq!((c.as_str(), *q), ("cup", 2), "{switched:?}");
    }

    let status = launched.interrupt(WATCHDOG);
    assert!(status.success(), "launcher exit: {status:?}");
    drop(outcomes);
    drop(rt);
    remove_run_leftovers(&prefix).unwrap();
    assert_eq!(run_leftovers(&prefix), Vec::<std::path::PathBuf>::new());
}
