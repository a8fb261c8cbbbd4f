//! Stale iceoryx2 resources: a node process that dies by SIGKILL leaves its node behind; the
//! launcher removes it at start and after a node's exit, under the graph's prefix only.
//!
//! The iceoryx2 node is this test binary itself, run (by the launcher) as the ignored
//! `iceoryx2_node_helper` with the prefix in an environment variable.

mod common;

use std::io::Write;
use std::process::{Command, Stdio};

use common::{unique_prefix, Harness, WATCHDOG};
use iceoryx2::prelude::*;
use sketchgrasp_launch::{config_for_prefix, Event, StaleReport};

const PREFIX_ENV: &str = "SKETCHGRASP_LAUNCH_TEST_PREFIX";
const UP: &str = "iceoryx2 helper node up";

/// Not a test: the child process of the tests below (ignored, so never reported as passing).
#[test]
#[ignore = "helper process for the stale-resource tests"]
fn iceoryx2_node_helper() {
    let prefix = std::env::var(PREFIX_ENV).expect("prefix variable");
    let config = config_for_prefix(&prefix).expect("config");
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .expect("node");
    let name: ServiceName = "launch/test".try_into().expect("service name");
    let service = node
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .open_or_create()
        .expect("service");
    let _publisher = service.publisher_builder().create().expect("publisher");
    println!("{UP}");
    std::io::stdout().flush().expect("flush");
    loop {
        // Parked until killed; spurious wake-ups just park again.
        std::thread::park();
    }
}

fn helper_command(prefix: &str) -> Command {
    let mut cmd = Command::new(std::env::current_exe().expect("test exe"));
    cmd.args([
        "--ignored",
        "--exact",
        "iceoryx2_node_helper",
        "--nocapture",
        "--test-threads=1",
    ])
    .env(PREFIX_ENV, prefix);
    cmd
}

/// (alive, dead) iceoryx2 nodes under `prefix`.
fn count_nodes(prefix: &str) -> (usize, usize) {
    let config = config_for_prefix(prefix).expect("config");
    let (mut alive, mut dead) = (0, 0);
    Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(_) => dead += 1,
            _ => {}
        }
        CallbackProgression::Continue
    })
    .expect("list nodes");
    (alive, dead)
}

/// Runs the helper outside any launcher, waits for it to be up, SIGKILLs it.
fn leave_a_dead_node(prefix: &str) {
    let mut child = helper_command(prefix)
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn helper");
    let stdout = child.stdout.take().expect("stdout");
    let up = std::io::BufRead::lines(std::io::BufReader::new(stdout))
        .map_while(Result::ok)
        .any(|l| l.contains(UP));
    assert!(up, "helper never came up");
    child.kill().expect("SIGKILL helper");
    child.wait().expect("reap helper");
}

#[test]
fn launcher_cleans_dead_nodes_at_start_and_after_a_kill() {
    let prefix = unique_prefix();
    leave_a_dead_node(&prefix);
    assert_eq!(
        count_nodes(&prefix),
        (0, 1),
        "the SIGKILLed helper left a dead node"
    );

    let h = Harness::new();
    let exe = std::env::current_exe().expect("test exe");
    let text = format!(
        r#"
[graph]
prefix = "{prefix}"
[[node]]
name = "iox"
executable = {exe:?}
args = ["--ignored", "--exact", "iceoryx2_node_helper", "--nocapture", "--test-threads=1"]
env = {{ {PREFIX_ENV} = "{{prefix}}" }}
ready = {{ log_line = "{UP}" }}
"#,
        exe = exe.display().to_string(),
    );
    let (tx, rx) = std::sync::mpsc::channel();
    let options = sketchgrasp_launch::LaunchOptions {
        events: Some(tx),
        ..sketchgrasp_launch::LaunchOptions::quiet()
    };
    let graph = sketchgrasp_launch::Launcher::start_with(h.plan(&text), options).expect("start");
    assert_eq!(graph.prefix(), prefix);
    graph.wait_ready(WATCHDOG).expect("helper ready");
    // The dead node from before was removed before the graph started; only the new one lives.
    assert_eq!(count_nodes(&prefix), (1, 0));

    graph.kill_node("iox", libc::SIGKILL).expect("kill");
    let outcome = graph.wait();
    let cleaned: Vec<StaleReport> = rx
        .try_iter()
        .filter_map(|e| match e {
            Event::StaleCleaned { report } => Some(report),
            _ => None,
        })
        .collect();
    assert_eq!(
        cleaned.len(),
        2,
        "one cleanup at start, one after the kill: {cleaned:?}"
    );
    assert!(
        cleaned.iter().all(|r| r.cleaned == 1 && r.failed == 0),
        "{cleaned:?}"
    );
    assert_eq!(count_nodes(&prefix), (0, 0));
    assert_eq!(
        outcome.nodes[0].last_exit,
        Some(sketchgrasp_launch::ExitKind::Signal(libc::SIGKILL))
    );
}

#[test]
fn other_prefixes_are_left_alone() {
    let ours = unique_prefix();
    let theirs = unique_prefix();
    leave_a_dead_node(&theirs);
    let report = sketchgrasp_launch::clean_stale_resources(&ours).expect("clean");
    assert_eq!(report, StaleReport::default());
    assert_eq!(count_nodes(&theirs), (0, 1));
    let report = sketchgrasp_launch::clean_stale_resources(&theirs).expect("clean");
    assert_eq!((report.cleaned, report.failed), (1, 0));
    assert_eq!(count_nodes(&theirs), (0, 0));
}
