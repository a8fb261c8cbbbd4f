//! The caller's side of a run: [`Launcher`] starts a plan, [`RunningGraph`] watches and stops it.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::supervisor::Supervisor;
use super::{
    Event, LaunchOptions, Msg, NodeState, NodeStatus, Outcome, Shared, SharedState, StopReason,
};
use crate::error::{ControlError, StartError, WaitError};
use crate::plan::{valid_prefix, Plan, PrefixChoice};
use crate::shm;

/// Cloneable, thread-safe way to ask a running graph to shut down (e.g. from a signal thread).
#[derive(Clone)]
pub struct ShutdownHandle {
    tx: Sender<Msg>,
}

impl ShutdownHandle {
    /// Asks the graph to shut down; returns at once. Harmless when already stopping.
    pub fn request(&self) {
        let _ = self.tx.send(Msg::Shutdown);
    }
}

/// Starts plans.
pub struct Launcher;

impl Launcher {
    /// Starts `plan` with default options (output and events printed).
    pub fn start(plan: Plan) -> Result<RunningGraph, StartError> {
        Launcher::start_with(plan, LaunchOptions::default())
    }

    /// Cleans stale iceoryx2 resources under the prefix and starts the supervisor, which starts
    /// the nodes in order. Returns at once; see [`RunningGraph::wait_ready`].
    pub fn start_with(plan: Plan, options: LaunchOptions) -> Result<RunningGraph, StartError> {
        let prefix = match (&options.prefix, &plan.prefix) {
            (Some(p), _) | (None, PrefixChoice::Fixed(p)) => p.clone(),
            (None, PrefixChoice::Auto) => unique_prefix(&plan.name),
        };
        if !valid_prefix(&prefix) {
            return Err(StartError::BadPrefix(prefix));
        }
        shm::config_for_prefix(&prefix)?;
        let shared = Arc::new(Shared {
            state: Mutex::new(SharedState {
                nodes: plan
                    .nodes
                    .iter()
                    .map(|n| NodeStatus {
                        name: n.name.clone(),
                        state: NodeState::Waiting,
                        pid: None,
                        restarts: 0,
                        last_exit: None,
                        was_ready: false,
                    })
                    .collect(),
                procs: vec![None; plan.nodes.len()],
                outcome: None,
                subscribers: options.events.iter().cloned().collect(),
            }),
            changed: Condvar::new(),
        });
        let (tx, rx) = mpsc::channel::<Msg>();
        let initial_clean = if plan.clean_stale_shm {
            Some(shm::clean_stale_resources(&prefix)?)
        } else {
            None
        };
        let names = plan.nodes.iter().map(|n| n.name.clone()).collect();
        let mut sup = Supervisor::new(
            plan,
            prefix.clone(),
            options,
            Arc::clone(&shared),
            tx.clone(),
        );
        let thread = std::thread::Builder::new()
            .name("launch-supervisor".into())
            .spawn(move || {
                if let Some(report) = initial_clean {
                    sup.stale_cleaned(report);
                }
                sup.run(rx)
            })
            .map_err(StartError::Thread)?;
        Ok(RunningGraph {
            shared,
            tx,
            thread: Some(thread),
            prefix,
            names,
        })
    }
}

fn unique_prefix(graph: &str) -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let short: String = graph.chars().take(16).collect();
    format!("sg_{short}_{}_{n}_{nanos:x}_", std::process::id())
}

/// A graph being supervised. Dropping it shuts the graph down and waits for that.
pub struct RunningGraph {
    shared: Arc<Shared>,
    tx: Sender<Msg>,
    thread: Option<JoinHandle<()>>,
    prefix: String,
    names: Vec<String>,
}

impl RunningGraph {
    /// The iceoryx2 prefix of this run (what `{prefix}` expanded to).
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Node names in start order.
    pub fn node_names(&self) -> &[String] {
        &self.names
    }

    /// A handle for requesting shutdown from another thread.
    pub fn shutdown_handle(&self) -> ShutdownHandle {
        ShutdownHandle {
            tx: self.tx.clone(),
        }
    }

    /// Events from now on (every subscriber gets every event).
    pub fn subscribe(&self) -> Receiver<Event> {
        let (tx, rx) = mpsc::channel();
        self.shared.lock().subscribers.push(tx);
        rx
    }

    /// A snapshot of every node, in start order.
    pub fn status(&self) -> Vec<NodeStatus> {
        self.shared.lock().nodes.clone()
    }

    /// A snapshot of one node.
    pub fn node_status(&self, name: &str) -> Option<NodeStatus> {
        self.shared
            .lock()
            .nodes
            .iter()
            .find(|n| n.name == name)
            .cloned()
    }

    /// The pid of the node's live process.
    pub fn pid_of(&self, name: &str) -> Option<u32> {
        self.node_status(name).and_then(|n| n.pid)
    }

    /// Sends `signal` (e.g. `libc::SIGKILL`) to the node's main process, as a crash would;
    /// the supervisor then applies the node's restart policy.
    pub fn kill_node(&self, name: &str, signal: i32) -> Result<(), ControlError> {
        let state = self.shared.lock();
        let index = state
            .nodes
            .iter()
            .position(|n| n.name == name)
            .ok_or_else(|| ControlError::UnknownNode(name.to_string()))?;
        let slot = state.procs[index]
            .as_ref()
            .ok_or_else(|| ControlError::NotRunning(name.to_string()))?;
        match slot.signal(signal, false) {
            Ok(true) => Ok(()),
            Ok(false) => Err(ControlError::NotRunning(name.to_string())),
            Err(e) => Err(ControlError::Signal {
                node: name.to_string(),
                message: e.to_string(),
            }),
        }
    }

    /// Blocks until `pred` holds for the node snapshot (then `true`), or until `timeout`
    /// passes or the graph has stopped without `pred` holding (then `false`). Wakes on every
    /// state change, never by polling.
    pub fn wait_until(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&[NodeStatus]) -> bool,
    ) -> bool {
        self.wait_state(timeout, |s| pred(&s.nodes))
    }

    fn wait_state(&self, timeout: Duration, mut pred: impl FnMut(&SharedState) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        let mut state = self.shared.lock();
        loop {
            if pred(&state) {
                return true;
            }
            let now = Instant::now();
            if state.outcome.is_some() || now >= deadline {
                return false;
            }
            state = self
                .shared
                .changed
                .wait_timeout(state, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// Blocks until every node is `Running`; fails when the graph stops first or on timeout.
    pub fn wait_ready(&self, timeout: Duration) -> Result<(), WaitError> {
        if self.wait_until(timeout, |nodes| {
            nodes.iter().all(|n| n.state == NodeState::Running)
        }) {
            return Ok(());
        }
        if let Some(outcome) = self.outcome() {
            return Err(WaitError::Stopped(Box::new(outcome)));
        }
        let not_ready = self
            .status()
            .into_iter()
            .filter(|n| n.state != NodeState::Running)
            .map(|n| format!("{} ({:?})", n.name, n.state))
            .collect();
        Err(WaitError::Timeout { not_ready })
    }

    /// The outcome, once the graph has stopped.
    pub fn outcome(&self) -> Option<Outcome> {
        self.shared.lock().outcome.clone()
    }

    /// Blocks until the graph stops on its own (or through a [`ShutdownHandle`]).
    pub fn wait(mut self) -> Outcome {
        self.join()
    }

    /// Shuts the graph down (SIGINT → SIGTERM → SIGKILL) and waits until every node is reaped.
    pub fn shutdown(mut self) -> Outcome {
        let _ = self.tx.send(Msg::Shutdown);
        self.join()
    }

    fn join(&mut self) -> Outcome {
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        self.shared
            .lock()
            .outcome
            .clone()
            .unwrap_or_else(|| Outcome {
                // Only reachable if the supervisor panicked; report what is known.
                reason: StopReason::Requested,
                nodes: self.status(),
                stuck: vec!["<supervisor thread panicked>".into()],
            })
    }
}

impl Drop for RunningGraph {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.tx.send(Msg::Shutdown);
            self.join();
        }
    }
}
