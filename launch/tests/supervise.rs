//! Supervision with real child processes (small `sh` scripts): restart policies and backoff,
//! max restarts, `required` nodes, ready conditions and start order, shutdown escalation,
//! and that no process outlives the graph.

mod common;

use std::time::Duration;

use common::{process_gone, wait_gone, Harness, WATCHDOG};
use sketchgrasp_launch::{Event, ExitKind, NodeState, StopReason};

fn restart_delays(events: &[Event], node: &str) -> Vec<Duration> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::Exited {
                node: n,
                restart_in: Some(d),
                ..
            } if n == node => Some(*d),
            _ => None,
        })
        .collect()
}

#[test]
fn on_failure_restarts_with_backoff_then_gives_up() {
    let h = Harness::new();
    h.script("fail", "exit 3");
    let (graph, mut events) = h.start(
        r#"
[[node]]
name = "flaky"
executable = "fail"
restart = "on-failure"
restart_delay_s = 0.01
restart_backoff = 2.0
restart_max_delay_s = 0.03
max_restarts = 3
"#,
    );
    events.wait_for(
        "give-up",
        |e| matches!(e, Event::GaveUp { node, .. } if node == "flaky"),
    );
    let outcome = graph.wait();
    let delays = restart_delays(&events.seen, "flaky");
    // 0.01, 0.02, then capped at 0.03; the fourth failure exhausts max_restarts = 3.
    let ms: Vec<u128> = delays.iter().map(|d| d.as_millis()).collect();
    assert_eq!(ms, [10, 20, 30]);
    let status = &outcome.nodes[0];
    assert_eq!(status.state, NodeState::Failed);
    assert_eq!(status.restarts, 3);
    assert_eq!(status.last_exit, Some(ExitKind::Code(3)));
    assert_eq!(outcome.reason, StopReason::AllExited);
    assert_eq!(outcome.exit_code(), 1);
}

#[test]
fn on_failure_does_not_restart_a_clean_exit_but_always_does() {
    let h = Harness::new();
    h.script("ok", "exit 0");
    let (graph, _events) = h.start(
        r#"
[[node]]
name = "once"
executable = "ok"
restart = "on-failure"
[[node]]
name = "again"
executable = "ok"
restart = "always"
restart_delay_s = 0.0
max_restarts = 2
"#,
    );
    let outcome = graph.wait();
    let once = outcome.nodes.iter().find(|n| n.name == "once").unwrap();
    assert_eq!((once.state.clone(), once.restarts), (NodeState::Exited, 0));
    assert_eq!(once.last_exit, Some(ExitKind::Code(0)));
    let again = outcome.nodes.iter().find(|n| n.name == "again").unwrap();
    assert_eq!(
        (again.state.clone(), again.restarts),
        (NodeState::Failed, 2)
    );
}

#[test]
fn restart_window_forgets_old_restarts() {
    let h = Harness::new();
    // Fails quickly twice, then the window (tiny) has passed before each next failure: the
    // delay never backs off beyond the first step and it never gives up until told to stop.
    h.script("fail", "exit 1");
    let (graph, mut events) = h.start(
        r#"
[[node]]
name = "n"
executable = "fail"
restart = "on-failure"
restart_delay_s = 0.02
restart_backoff = 10.0
max_restarts = 1
restart_window_s = 0.001
"#,
    );
    // Four restarts with max_restarts = 1 is only possible if old restarts leave the window.
    assert!(
        graph.wait_until(WATCHDOG, |n| n[0].restarts >= 4),
        "{:?}",
        graph.status()
    );
    let outcome = graph.shutdown();
    assert_eq!(outcome.reason, StopReason::Requested);
    events.until_stopped();
    assert!(
        !events
            .seen
            .iter()
            .any(|e| matches!(e, Event::GaveUp { .. })),
        "{:#?}",
        events.seen
    );
}

#[test]
fn required_node_exit_stops_the_graph_and_reaps_everything() {
    let h = Harness::new();
    h.script("forever", "echo up\nexec sleep 1000");
    h.script("short", "exit 0");
    let (graph, mut events) = h.start(
        r#"
[graph]
sigint_grace_s = 5.0
[[node]]
name = "server"
executable = "forever"
ready = { log_line = "up" }
[[node]]
name = "oneshot"
executable = "short"
after = ["server"]
required = true
"#,
    );
    let spawned = events.wait_for(
        "server spawn",
        |e| matches!(e, Event::Spawned { node, .. } if node == "server"),
    );
    let Event::Spawned { pid, .. } = spawned else {
        unreachable!()
    };
    let outcome = graph.wait();
    match &outcome.reason {
        StopReason::RequiredNodeStopped {
            node,
            exit,
            gave_up,
        } => {
            assert_eq!(node, "oneshot");
            assert_eq!(exit, &ExitKind::Code(0));
            assert!(!gave_up);
        }
        other => panic!("expected the required node to stop the graph, got {other:?}"),
    }
    assert_eq!(outcome.exit_code(), 0);
    let server = outcome.nodes.iter().find(|n| n.name == "server").unwrap();
    // `sleep` does not handle SIGINT: it died of it at the first escalation step.
    assert_eq!(server.last_exit, Some(ExitKind::Signal(libc::SIGINT)));
    assert!(process_gone(pid), "server pid {pid} outlived the graph");
    assert!(outcome.stuck.is_empty());
}

#[test]
fn a_failing_required_node_gives_exit_code_one() {
    let h = Harness::new();
    h.script("fail", "exit 7");
    let (graph, _events) = h.start(
        r#"
[[node]]
name = "core"
executable = "fail"
required = true
restart = "on-failure"
restart_delay_s = 0.0
max_restarts = 1
"#,
    );
    let outcome = graph.wait();
    assert!(
        matches!(&outcome.reason, StopReason::RequiredNodeStopped { node, exit: ExitKind::Code(7), gave_up: true } if node == "core"),
        "{:?}",
        outcome.reason
    );
    assert_eq!(outcome.nodes[0].restarts, 1);
    assert_eq!(outcome.exit_code(), 1);
}

#[test]
fn shutdown_escalates_sigint_sigterm_sigkill() {
    let h = Harness::new();
    h.script("polite", "echo up\nexec sleep 1000");
    h.script("stubborn_int", "trap '' INT\necho up\nexec sleep 1000");
    h.script("stubborn", "trap '' INT TERM\necho up\nexec sleep 1000");
    let (graph, mut events) = h.start(
        r#"
[graph]
sigint_grace_s = 0.2
sigterm_grace_s = 0.2
[[node]]
name = "polite"
executable = "polite"
ready = { log_line = "up" }
[[node]]
name = "int-proof"
executable = "stubborn_int"
ready = { log_line = "up" }
[[node]]
name = "deaf"
executable = "stubborn"
ready = { log_line = "up" }
"#,
    );
    graph.wait_ready(WATCHDOG).expect("all ready");
    let pids: Vec<u32> = graph
        .status()
        .iter()
        .map(|n| n.pid.expect("live pid"))
        .collect();
    let outcome = graph.shutdown();
    let exit_of = |name: &str| {
        outcome
            .nodes
            .iter()
            .find(|n| n.name == name)
            .unwrap()
            .last_exit
            .clone()
    };
    assert_eq!(exit_of("polite"), Some(ExitKind::Signal(libc::SIGINT)));
    assert_eq!(exit_of("int-proof"), Some(ExitKind::Signal(libc::SIGTERM)));
    assert_eq!(exit_of("deaf"), Some(ExitKind::Signal(libc::SIGKILL)));
    assert_eq!(outcome.reason, StopReason::Requested);
    assert_eq!(outcome.exit_code(), 0);
    let steps: Vec<(i32, Vec<String>)> = events
        .until_stopped()
        .iter()
        .filter_map(|e| match e {
            Event::Escalate { signal, nodes } => Some((*signal, nodes.clone())),
            _ => None,
        })
        .collect();
    let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    assert_eq!(
        steps,
        [
            (libc::SIGINT, names(&["polite", "int-proof", "deaf"])),
            (libc::SIGTERM, names(&["int-proof", "deaf"])),
            (libc::SIGKILL, names(&["deaf"])),
        ]
    );
    for pid in pids {
        assert!(process_gone(pid), "pid {pid} survived shutdown");
    }
}

#[test]
fn nodes_start_in_order_after_readiness() {
    let h = Harness::new();
    h.script("flag", "touch \"$1\"\nexec sleep 1000");
    h.script("log", "echo starting\necho now ready\nexec sleep 1000");
    h.script("plain", "exec sleep 1000");
    let (graph, mut events) = h.start(
        r#"
[[node]]
name = "third"
executable = "plain"
after = ["second"]
[[node]]
name = "second"
executable = "log"
after = ["first"]
ready = { log_line = "now ready", timeout_s = 20.0 }
[[node]]
name = "first"
executable = "flag"
args = ["{graph_dir}/{node}.flag"]
ready = { file_exists = "{node}.flag", timeout_s = 20.0 }
"#,
    );
    graph.wait_ready(WATCHDOG).expect("all ready");
    assert!(h.dir.path().join("first.flag").exists());
    let order: Vec<String> = {
        events.wait_for(
            "third ready",
            |e| matches!(e, Event::Ready { node } if node == "third"),
        );
        events
            .seen
            .iter()
            .filter_map(|e| match e {
                Event::Spawned { node, .. } => Some(format!("spawn {node}")),
                Event::Ready { node } => Some(format!("ready {node}")),
                _ => None,
            })
            .collect()
    };
    assert_eq!(
        order,
        [
            "spawn first",
            "ready first",
            "spawn second",
            "ready second",
            "spawn third",
            "ready third"
        ]
    );
    drop(graph);
}

#[test]
fn ready_timeout_kills_the_node_and_blocks_its_dependents() {
    let h = Harness::new();
    h.script("silent", "exec sleep 1000");
    let (graph, mut events) = h.start(
        r#"
[[node]]
name = "mute"
executable = "silent"
ready = { log_line = "never printed", timeout_s = 0.1 }
[[node]]
name = "dependent"
executable = "silent"
after = ["mute"]
"#,
    );
    let outcome = graph.wait();
    events.until_stopped();
    assert!(events
        .seen
        .iter()
        .any(|e| matches!(e, Event::ReadyTimeout { node } if node == "mute")));
    let mute = &outcome.nodes.iter().find(|n| n.name == "mute").unwrap();
    assert!(
        matches!(mute.last_exit, Some(ExitKind::NotStarted(_))),
        "{:?}",
        mute.last_exit
    );
    let dep = outcome
        .nodes
        .iter()
        .find(|n| n.name == "dependent")
        .unwrap();
    assert_eq!(dep.state, NodeState::Blocked);
    assert!(!events
        .seen
        .iter()
        .any(|e| matches!(e, Event::Spawned { node, .. } if node == "dependent")));
    assert_eq!(outcome.exit_code(), 1);
}

#[test]
fn killed_node_is_restarted_with_a_new_pid() {
    let h = Harness::new();
    h.script("serve", "echo up\nexec sleep 1000");
    let (graph, mut events) = h.start(
        r#"
[[node]]
name = "encoder"
executable = "serve"
restart = "on-failure"
restart_delay_s = 0.01
ready = { log_line = "up" }
"#,
    );
    graph.wait_ready(WATCHDOG).expect("ready");
    let first = graph.pid_of("encoder").expect("pid");
    graph.kill_node("encoder", libc::SIGKILL).expect("kill");
    assert!(graph.wait_until(WATCHDOG, |n| n[0].restarts == 1
        && n[0].state == NodeState::Running));
    let second = graph.pid_of("encoder").expect("pid after restart");
    assert_ne!(first, second);
    events.wait_for("exit by SIGKILL", |e| {
        matches!(e, Event::Exited { node, exit: ExitKind::Signal(9), restart_in: Some(_) } if node == "encoder")
    });
    assert!(graph.kill_node("nope", libc::SIGKILL).is_err());
    let outcome = graph.shutdown();
    assert_eq!(outcome.exit_code(), 0);
    assert!(process_gone(second));
}

#[test]
fn leftover_children_of_a_node_are_killed_with_it() {
    let h = Harness::new();
    // Starts a grandchild in the node's process group, reports its pid, then exits.
    h.script("spawner", "sleep 1000 &\necho child $!\nexit 0");
    let (graph, mut events) = h.start(
        r#"
[[node]]
name = "spawner"
executable = "spawner"
"#,
    );
    let line = events.wait_for(
        "child pid",
        |e| matches!(e, Event::Output { line, .. } if line.starts_with("child ")),
    );
    let Event::Output { line, .. } = line else {
        unreachable!()
    };
    let child: u32 = line["child ".len()..].trim().parse().expect("pid");
    let outcome = graph.wait();
    assert_eq!(outcome.exit_code(), 0);
    assert!(wait_gone(child), "grandchild {child} outlived its node");
}

#[test]
fn spawn_failure_counts_as_a_failed_start() {
    let h = Harness::new();
    h.script("ok", "exit 0");
    std::fs::create_dir(h.dir.path().join("work")).unwrap();
    let plan = h.plan("[[node]]\nname = \"b\"\nexecutable = \"ok\"\ncwd = \"work\"\n");
    // Valid when checked, gone when spawned: the spawn itself fails.
    std::fs::remove_dir(h.dir.path().join("work")).unwrap();
    let (graph, mut events) = h.start_plan(plan);
    let outcome = graph.wait();
    events.until_stopped();
    assert!(events
        .seen
        .iter()
        .any(|e| matches!(e, Event::SpawnFailed { node, .. } if node == "b")));
    assert!(matches!(
        outcome.nodes[0].last_exit,
        Some(ExitKind::NotStarted(_))
    ));
    assert_eq!(outcome.exit_code(), 1);
}

#[test]
fn substitutes_prefix_and_forwards_output() {
    let h = Harness::new();
    h.script(
        "echoer",
        "echo \"prefix=$1 node=$2 env=$SG_TEST\"\necho oops >&2",
    );
    let (graph, mut events) = h.start(
        r#"
[[node]]
name = "echoer"
executable = "echoer"
args = ["{prefix}", "{node}"]
env = { SG_TEST = "{graph}-{{x}}" }
"#,
    );
    let prefix = graph.prefix().to_string();
    let outcome = graph.wait();
    events.until_stopped();
    let lines: Vec<(sketchgrasp_launch::Stream, String)> = events
        .seen
        .iter()
        .filter_map(|e| match e {
            Event::Output { node, stream, line } if node == "echoer" => {
                Some((*stream, line.clone()))
            }
            _ => None,
        })
        .collect();
    assert!(
        lines.contains(&(
            sketchgrasp_launch::Stream::Stdout,
            format!("prefix={prefix} node=echoer env=graph-{{x}}")
        )),
        "{lines:?}"
    );
    assert!(
        lines.contains(&(sketchgrasp_launch::Stream::Stderr, "oops".to_string())),
        "{lines:?}"
    );
    assert_eq!(outcome.exit_code(), 0);
}

#[test]
fn dropping_the_handle_shuts_down() {
    let h = Harness::new();
    h.script("serve", "exec sleep 1000");
    let (graph, _events) = h.start("[[node]]\nname = \"s\"\nexecutable = \"serve\"\n");
    assert!(graph.wait_until(WATCHDOG, |n| n[0].pid.is_some()));
    let pid = graph.pid_of("s").unwrap();
    drop(graph);
    assert!(process_gone(pid));
}
