//! Running a [`Plan`](crate::Plan): the supervisor thread and the [`RunningGraph`] handle.
//!
//! One supervisor thread owns all node state. Child waiter and output threads, and the handle,
//! talk to it through one channel; it sleeps in `recv_timeout` until a message arrives or the
//! next deadline (a restart delay, a ready timeout, a shutdown grace) is due, so nothing spins.
//! The only periodic check is a `file_exists` ready condition (there is no inotify here), at
//! [`FILE_READY_RECHECK`] while some node waits on one.
//!
//! Lifecycle of a node: `Waiting` (for its `after` nodes to be ready) → `Starting` (spawned,
//! ready condition pending) → `Running` → on exit, by policy, `Backoff` (restart timer) or a
//! final `Exited` / `Failed`. A node whose `after` node ended without ever being ready is
//! `Blocked`. The graph stops when asked to, when a `required` node ends for good, or when every
//! node has ended; then all live nodes get SIGINT → (grace) SIGTERM → (grace) SIGKILL, to their
//! whole process group, and everything is reaped before [`RunningGraph::wait`] returns.

mod describe;
mod handle;
mod lifecycle;
mod supervisor;

pub use handle::{Launcher, RunningGraph, ShutdownHandle};

use std::sync::mpsc::Sender;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

use crate::process::{ChildMsg, ExitKind, ProcSlot, Stream};
use crate::shm::StaleReport;

/// How often a pending `file_exists` ready condition is rechecked.
pub const FILE_READY_RECHECK: Duration = Duration::from_millis(20);

/// Options of one run.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// Overrides the plan's prefix (e.g. a test's unique prefix).
    pub prefix: Option<String>,
    /// Print each child's output line as `[node] line` (stdout to stdout, stderr to stderr).
    pub print_output: bool,
    /// Print lifecycle events (`[launch] ...`) to stderr.
    pub print_events: bool,
    /// Receives every event from the very first one (a later [`RunningGraph::subscribe`] can
    /// miss the start).
    pub events: Option<Sender<Event>>,
}

impl Default for LaunchOptions {
    fn default() -> Self {
        LaunchOptions {
            prefix: None,
            print_output: true,
            print_events: true,
            events: None,
        }
    }
}

impl LaunchOptions {
    /// No printing: events and output only through [`RunningGraph::subscribe`].
    pub fn quiet() -> Self {
        LaunchOptions {
            prefix: None,
            print_output: false,
            print_events: false,
            events: None,
        }
    }
}

/// Where a node is in its lifecycle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NodeState {
    /// Waiting for the nodes in its `after` list to become ready.
    Waiting,
    /// Spawned; its ready condition is not met yet.
    Starting,
    /// Ready and running.
    Running,
    /// Exited; restarts when the delay is over.
    Backoff,
    /// Exited and will not be restarted.
    Exited,
    /// Gave up: restarts exhausted, or it failed during shutdown's escalation.
    Failed,
    /// Never started: a node in its `after` list ended without being ready.
    Blocked,
    /// Being shut down.
    Stopping,
}

impl NodeState {
    /// Whether the node is done for this run.
    pub fn is_final(&self) -> bool {
        matches!(
            self,
            NodeState::Exited | NodeState::Failed | NodeState::Blocked
        )
    }
}

/// A snapshot of one node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeStatus {
    pub name: String,
    pub state: NodeState,
    /// The live process, if any.
    pub pid: Option<u32>,
    /// How many times it was restarted in this run.
    pub restarts: u32,
    /// How its last process ended.
    pub last_exit: Option<ExitKind>,
    /// Whether it was ready at least once.
    pub was_ready: bool,
}

/// Why the graph stopped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopReason {
    /// [`RunningGraph::shutdown`] / [`ShutdownHandle::request`] (e.g. SIGINT to the launcher).
    Requested,
    /// A `required` node ended and will not be restarted.
    RequiredNodeStopped {
        node: String,
        exit: ExitKind,
        gave_up: bool,
    },
    /// Every node ended on its own.
    AllExited,
}

/// The end of a run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcome {
    pub reason: StopReason,
    pub nodes: Vec<NodeStatus>,
    /// Node processes that did not go away even after SIGKILL (should be empty).
    pub stuck: Vec<String>,
}

impl Outcome {
    /// The launcher's exit code: 0 for a requested shutdown, a required node that exited with
    /// code 0, or every node ending with code 0 on its own; 1 otherwise.
    pub fn exit_code(&self) -> i32 {
        let ok = match &self.reason {
            StopReason::Requested => true,
            StopReason::RequiredNodeStopped { exit, gave_up, .. } => exit.success() && !gave_up,
            StopReason::AllExited => self.nodes.iter().all(|n| {
                n.state == NodeState::Exited && n.last_exit.as_ref().is_some_and(ExitKind::success)
            }),
        };
        if ok && self.stuck.is_empty() {
            0
        } else {
            1
        }
    }
}

/// Something that happened in the graph, in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// iceoryx2 resources of dead nodes were removed.
    StaleCleaned {
        report: StaleReport,
    },
    Spawned {
        node: String,
        pid: u32,
        restarts: u32,
    },
    SpawnFailed {
        node: String,
        message: String,
    },
    Ready {
        node: String,
    },
    ReadyTimeout {
        node: String,
    },
    /// A node's process ended; `restart_in` is the delay when a restart follows.
    Exited {
        node: String,
        exit: ExitKind,
        restart_in: Option<Duration>,
    },
    /// Restarts exhausted within the window.
    GaveUp {
        node: String,
        restarts_in_window: u32,
    },
    Blocked {
        node: String,
        because_of: String,
    },
    Output {
        node: String,
        stream: Stream,
        line: String,
    },
    /// Shutdown escalated to this signal for the nodes still alive.
    Escalate {
        signal: i32,
        nodes: Vec<String>,
    },
    Stopping {
        reason: StopReason,
    },
    Stopped {
        outcome: Outcome,
    },
}

enum Msg {
    Child(ChildMsg),
    Shutdown,
}

impl From<ChildMsg> for Msg {
    fn from(m: ChildMsg) -> Self {
        Msg::Child(m)
    }
}

struct SharedState {
    nodes: Vec<NodeStatus>,
    procs: Vec<Option<Arc<ProcSlot>>>,
    outcome: Option<Outcome>,
    subscribers: Vec<Sender<Event>>,
}

struct Shared {
    state: Mutex<SharedState>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, SharedState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}
