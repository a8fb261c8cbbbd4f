//! SIGINT to the launcher's own process becomes an orderly graph shutdown with exit code 0.
//! (Alone in its test binary: it signals the whole test process.)

mod common;

use common::{process_gone, Harness, WATCHDOG};
use sketchgrasp_launch::{shutdown_on_termination_signals, ExitKind, StopReason};

#[test]
fn sigint_to_the_launcher_shuts_the_graph_down() {
    let h = Harness::new();
    h.script("serve", "echo up\nexec sleep 1000");
    let (graph, _events) = h.start(
        r#"
[[node]]
name = "a"
executable = "serve"
ready = { log_line = "up" }
[[node]]
name = "b"
executable = "serve"
ready = { log_line = "up" }
"#,
    );
    shutdown_on_termination_signals(graph.shutdown_handle()).expect("install handler");
    graph.wait_ready(WATCHDOG).expect("ready");
    let pids: Vec<u32> = graph.status().iter().filter_map(|n| n.pid).collect();
    assert_eq!(pids.len(), 2);
    // SAFETY: signalling our own pid; the handler installed above turns it into a request.
    assert_eq!(unsafe { libc::kill(libc::getpid(), libc::SIGINT) }, 0);
    let outcome = graph.wait();
    assert_eq!(outcome.reason, StopReason::Requested);
    assert_eq!(outcome.exit_code(), 0);
    for n in &outcome.nodes {
        assert_eq!(n.last_exit, Some(ExitKind::Signal(libc::SIGINT)), "{n:?}");
    }
    for pid in pids {
        assert!(process_gone(pid), "{pid} survived");
    }
}
