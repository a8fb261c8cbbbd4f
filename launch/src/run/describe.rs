//! One line of text per event, for the launcher's own log (`print_events`).

use super::{Event, StopReason};
use crate::process;

pub(super) fn describe(event: &Event) -> Option<String> {
    Some(match event {
        Event::StaleCleaned { report } => format!(
            "removed stale iceoryx2 resources of {} dead node(s) ({} could not be removed)",
            report.cleaned, report.failed
        ),
        Event::Spawned {
            node,
            pid,
            restarts,
        } if *restarts > 0 => {
            format!("{node}: started, pid {pid} (restart {restarts})")
        }
        Event::Spawned { node, pid, .. } => format!("{node}: started, pid {pid}"),
        Event::SpawnFailed { node, message } => format!("{node}: cannot start: {message}"),
        Event::Ready { node } => format!("{node}: ready"),
        Event::ReadyTimeout { node } => {
            format!("{node}: not ready within its ready timeout, killing it")
        }
        Event::Exited {
            node,
            exit,
            restart_in: Some(d),
        } => {
            format!("{node}: {exit}; restarting in {:.2} s", d.as_secs_f64())
        }
        Event::Exited {
            node,
            exit,
            restart_in: None,
        } => format!("{node}: {exit}"),
        Event::GaveUp {
            node,
            restarts_in_window,
        } => {
            format!("{node}: giving up after {restarts_in_window} restart(s) within its window")
        }
        Event::Blocked { node, because_of } => {
            format!("{node}: not started: {because_of} never became ready")
        }
        Event::Output { .. } => return None,
        Event::Escalate { signal, nodes } => {
            format!(
                "sending {} to {}",
                process::signal_name(*signal),
                nodes.join(", ")
            )
        }
        Event::Stopping { reason } => match reason {
            StopReason::Requested => "shutting down (requested)".into(),
            StopReason::RequiredNodeStopped { node, exit, .. } => {
                format!("shutting down: required node {node} ended ({exit})")
            }
            StopReason::AllExited => "all nodes ended".into(),
        },
        Event::Stopped { outcome } => format!("stopped (exit code {})", outcome.exit_code()),
    })
}
