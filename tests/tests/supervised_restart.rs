//! Supervision end to end: the real graph runs under the real launcher (in its own process, as
//! `sketchgrasp launch FILE` would run it); the image encoder is SIGKILLed mid-run, and the
//! launcher alone restarts it (`restart = "on-failure"`), frames flow again, and SIGINT to the
//! launcher shuts everything down leaving no shared memory of the run behind.

use std::time::Duration;

use sketchgrasp_e2e::{launch_pipeline, wait_outcomes, Launched, Net, Scratch};
use sketchgrasp_ipc_types::{names, GraspOutcome};
use sketchgrasp_service_runtime::{remove_run_leftovers, run_leftovers, Runtime};

const NODE: &str = env!("CARGO_BIN_EXE_sketchgrasp-e2e-node");
/// Watchdog: the test fails when an awaited line or outcome does not come for this long.
const WATCHDOG: Duration = Duration::from_secs(120);

#[test]
fn the_launcher_restarts_a_killed_image_encoder_and_frames_flow_again() {
    kill_and_restart("sup", true);
}

/// With the launcher's cleanup off, the restarted encoder (or a peer that saw it die) must
/// reclaim the dead node's iceoryx2 resources itself.
#[test]
fn a_restarted_encoder_reclaims_the_dead_node_without_the_launcher() {
    kill_and_restart("nocl", false);
}

fn kill_and_restart(tag: &str, launcher_cleans: bool) {
    let prefix = format!("sge2e_{tag}_{}_", std::process::id());
    let dir = Scratch::new(&format!("sketchgrasp-e2e-{tag}-"));
    // Subscribed before the graph starts, so no outcome is missed.
    let rt = Runtime::new(&prefix, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    // A short frame timeout: the frame lost with the killed encoder is skipped quickly.
    let source = [
        "--sketch",
        "builtin:banana",
        "--lockstep",
        "--frame-timeout-ms",
        "500",
    ];
    let mut launched = launch_pipeline(
        &Net::tiny(),
        NODE,
        &dir.0,
        &prefix,
        &source,
        launcher_cleans,
        false,
    );

    let line = launched.wait_line(WATCHDOG, |l| {
        l.starts_with("[launch] image-encoder: started, pid")
    });
    let victim = Launched::parse_started_pid(&line).expect("a pid in the launcher's log");
    let mut before = 0;
    wait_outcomes(&rt, &outcomes, WATCHDOG, |h| {
        before = before.max(h.seq);
        h.seq >= 2
    })
    .unwrap();
    launched.wait_line(WATCHDOG, |l| l.contains("[launch] sketch-source: ready"));

    // SIGKILL: a crash, no cleanup of its ports or shared memory.
    // SAFETY: kill(2) on the encoder the launcher reported; it is alive (frames flowed).
    assert_eq!(unsafe { libc::kill(victim as i32, libc::SIGKILL) }, 0);
    launched.wait_line(WATCHDOG, |l| {
        l.starts_with("[launch] image-encoder: killed by signal 9 (SIGKILL); restarting in")
    });
    let line = launched.wait_line(WATCHDOG, |l| {
        l.starts_with("[launch] image-encoder: started, pid") && l.ends_with("(restart 1)")
    });
    let restarted = Launched::parse_started_pid(&line).unwrap();
    assert_ne!(restarted, victim);
    launched.wait_line(WATCHDOG, |l| l == "[launch] image-encoder: ready");

    let mut after = 0;
    wait_outcomes(&rt, &outcomes, WATCHDOG, |h| {
        after = after.max(h.seq);
        h.seq >= before + 3
    })
    .unwrap_or_else(|e| panic!("{e}: last outcome {after}, killed after {before}"));
    assert!(after >= before + 3);

    // The dead encoder's iceoryx2 node was reclaimed: by the launcher after the exit, else by
    // a node (the restarted encoder at its start, or a peer woken by the death); none is left.
    launched.drain();
    let by_launcher = launched
        .log
        .iter()
        .any(|l| l.contains("[launch] removed stale iceoryx2 resources of 1 dead node(s)"));
    assert_eq!(by_launcher, launcher_cleans);
    let report = sketchgrasp_launch::clean_stale_resources(&prefix).unwrap();
    assert_eq!((report.cleaned, report.failed), (0, 0), "{report:?}");
    assert!(report.alive >= 7, "six nodes and this test: {report:?}");

    let status = launched.interrupt(WATCHDOG);
    assert!(status.success(), "launcher exit: {status:?}");
    assert!(
        launched
            .log
            .iter()
            .any(|l| l.starts_with("[launch] image-encoder") && l.contains("1 restart(s)")),
        "the final summary counts one restart"
    );
    assert!(
        !launched
            .log
            .iter()
            .any(|l| l.contains("sending SIGTERM") || l.contains("sending SIGKILL")),
        "every node stopped on SIGINT"
    );
    drop(outcomes);
    drop(rt);
    remove_run_leftovers(&prefix).unwrap();
    assert_eq!(run_leftovers(&prefix), Vec::<std::path::PathBuf>::new());
}
