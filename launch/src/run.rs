//! Running a [`Plan`]: the supervisor thread and the [`RunningGraph`] handle.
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

use std::collections::VecDeque;
use std::io::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::{ControlError, StartError, WaitError};
use crate::plan::{valid_prefix, Plan, PrefixChoice, ReadyCondition};
use crate::process::{self, ChildMsg, ExitKind, ProcSlot, SpawnSpec, Stream};
use crate::shm::{self, StaleReport};
use crate::spec::RestartPolicy;
use crate::template::{self, Vars};

/// How often a pending `file_exists` ready condition is rechecked.
pub const FILE_READY_RECHECK: Duration = Duration::from_millis(20);

/// How long to wait for SIGKILLed processes to be reaped before reporting them as stuck.
const KILL_REAP_LIMIT: Duration = Duration::from_secs(10);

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

struct NodeRt {
    generation: u64,
    proc: Option<Arc<ProcSlot>>,
    /// Start times of restarts inside the current window.
    restart_times: VecDeque<Instant>,
    restart_at: Option<Instant>,
    ready_deadline: Option<Instant>,
    ready_path: Option<std::path::PathBuf>,
    /// Killed for missing the ready timeout: counts as a failure whatever the exit code.
    start_failed: bool,
}

struct Supervisor {
    plan: Plan,
    prefix: String,
    graph_dir: String,
    options: LaunchOptions,
    shared: Arc<Shared>,
    tx: Sender<Msg>,
    rt: Vec<NodeRt>,
    stop: Option<StopReason>,
}

impl Supervisor {
    fn new(
        plan: Plan,
        prefix: String,
        options: LaunchOptions,
        shared: Arc<Shared>,
        tx: Sender<Msg>,
    ) -> Self {
        let rt = plan
            .nodes
            .iter()
            .map(|_| NodeRt {
                generation: 0,
                proc: None,
                restart_times: VecDeque::new(),
                restart_at: None,
                ready_deadline: None,
                ready_path: None,
                start_failed: false,
            })
            .collect();
        let graph_dir = plan.graph_dir.display().to_string();
        Supervisor {
            plan,
            prefix,
            graph_dir,
            options,
            shared,
            tx,
            rt,
            stop: None,
        }
    }

    fn emit(&self, event: Event) {
        if self.options.print_events {
            if let Some(line) = describe(&event) {
                let _ = writeln!(std::io::stderr(), "[launch] {line}");
            }
        }
        let mut state = self.shared.lock();
        state.subscribers.retain(|s| s.send(event.clone()).is_ok());
    }

    fn set_state(&self, index: usize, f: impl FnOnce(&mut NodeStatus)) {
        let mut state = self.shared.lock();
        f(&mut state.nodes[index]);
        state.procs[index] = self.rt[index].proc.clone();
        drop(state);
        self.shared.changed.notify_all();
    }

    fn state_of(&self, index: usize) -> NodeState {
        self.shared.lock().nodes[index].state.clone()
    }

    fn stale_cleaned(&self, report: StaleReport) {
        if report.cleaned > 0 || report.failed > 0 {
            self.emit(Event::StaleCleaned { report });
        }
    }

    fn clean_stale(&self) {
        if self.plan.clean_stale_shm {
            // A failure to list is not fatal mid-run; the next exit or run tries again.
            if let Ok(report) = shm::clean_stale_resources(&self.prefix) {
                self.stale_cleaned(report);
            }
        }
    }

    fn run(&mut self, rx: Receiver<Msg>) {
        loop {
            self.advance();
            if self.stop.is_some() {
                break;
            }
            let timeout = self
                .next_wakeup()
                .map(|t| t.saturating_duration_since(Instant::now()));
            let msg = match timeout {
                Some(t) => rx.recv_timeout(t),
                None => rx.recv().map_err(|_| RecvTimeoutError::Disconnected),
            };
            match msg {
                Ok(Msg::Shutdown) => self.stop = Some(StopReason::Requested),
                Ok(Msg::Child(m)) => self.on_child(m),
                Err(RecvTimeoutError::Timeout) => {}
                // The handle keeps a sender; this means it is gone: stop.
                Err(RecvTimeoutError::Disconnected) => self.stop = Some(StopReason::Requested),
            }
        }
        let reason = self.stop.clone().unwrap_or(StopReason::Requested);
        self.emit(Event::Stopping {
            reason: reason.clone(),
        });
        let stuck = self.shutdown(&rx);
        self.clean_stale();
        // Every node is reaped: nothing of the run may stay in /dev/shm (unless a process outside
        // the graph still uses the prefix; the last one removes it).
        if stuck.is_empty() {
            let _ = shm::remove_run_leftovers_if_unused(&self.prefix);
        }
        let outcome = Outcome {
            reason,
            nodes: self.shared.lock().nodes.clone(),
            stuck,
        };
        self.emit(Event::Stopped {
            outcome: outcome.clone(),
        });
        self.shared.lock().outcome = Some(outcome);
        self.shared.changed.notify_all();
    }

    fn next_wakeup(&self) -> Option<Instant> {
        let mut next: Option<Instant> = None;
        let mut consider = |t: Option<Instant>| {
            if let Some(t) = t {
                next = Some(next.map_or(t, |n| n.min(t)));
            }
        };
        for rt in &self.rt {
            consider(rt.restart_at);
            consider(rt.ready_deadline);
            if rt.ready_path.is_some() && rt.ready_deadline.is_some() {
                consider(Some(Instant::now() + FILE_READY_RECHECK));
            }
        }
        next
    }

    /// Starts what can start, fires due timers, checks the stop conditions.
    fn advance(&mut self) {
        let now = Instant::now();
        for index in 0..self.rt.len() {
            if self.stop.is_some() {
                return;
            }
            match self.state_of(index) {
                NodeState::Waiting => self.maybe_start(index),
                NodeState::Backoff if self.rt[index].restart_at.is_some_and(|t| t <= now) => {
                    self.rt[index].restart_at = None;
                    let window = self.plan.nodes[index].restart.window;
                    let rt = &mut self.rt[index];
                    rt.restart_times.push_back(now);
                    while rt
                        .restart_times
                        .front()
                        .is_some_and(|&t| now.duration_since(t) > window)
                    {
                        rt.restart_times.pop_front();
                    }
                    self.set_state(index, |s| s.restarts += 1);
                    self.spawn(index);
                }
                NodeState::Starting => self.check_ready(index, now),
                _ => {}
            }
        }
        if self.stop.is_none() {
            let state = self.shared.lock();
            if state.nodes.iter().all(|n| n.state.is_final()) {
                drop(state);
                self.stop = Some(StopReason::AllExited);
            }
        }
    }

    fn maybe_start(&mut self, index: usize) {
        let deps = self.plan.nodes[index].after.clone();
        let snapshot = self.shared.lock().nodes.clone();
        for dep in &deps {
            let Some(d) = snapshot.iter().find(|n| &n.name == dep) else {
                continue;
            };
            if !d.was_ready {
                if d.state.is_final() {
                    self.set_state(index, |s| s.state = NodeState::Blocked);
                    let node = self.plan.nodes[index].name.clone();
                    self.emit(Event::Blocked {
                        node,
                        because_of: dep.clone(),
                    });
                    self.check_required_final(
                        index,
                        ExitKind::NotStarted(format!("{dep} never became ready")),
                        true,
                    );
                }
                return;
            }
        }
        self.spawn(index);
    }

    fn vars(&self, index: usize) -> Vars<'_> {
        Vars {
            prefix: &self.prefix,
            node: &self.plan.nodes[index].name,
            graph: &self.plan.name,
            graph_dir: &self.graph_dir,
        }
    }

    fn spawn(&mut self, index: usize) {
        let node = &self.plan.nodes[index];
        let vars = self.vars(index);
        // Templates were checked during validation; a failure here would be a launcher bug,
        // reported as a failed start rather than a panic.
        let rendered = render_node(node, &vars);
        let name = node.name.clone();
        self.rt[index].generation += 1;
        let generation = self.rt[index].generation;
        let result = rendered.map_err(|e| e.to_string()).and_then(
            |Rendered {
                 args,
                 env,
                 ready_path: path,
             }| {
                let spec = SpawnSpec {
                    index,
                    generation,
                    executable: &node.executable,
                    args,
                    env,
                    cwd: &node.cwd,
                };
                process::spawn(spec, &self.tx)
                    .map(|slot| (slot, path))
                    .map_err(|e| e.to_string())
            },
        );
        match result {
            Ok((slot, path)) => {
                let pid = slot.pid as u32;
                let rt = &mut self.rt[index];
                rt.proc = Some(slot);
                rt.start_failed = false;
                rt.ready_path = path.map(|p| self.plan.graph_dir.join(p));
                let immediate = matches!(node.ready, ReadyCondition::ProcessStarted);
                rt.ready_deadline = if immediate {
                    None
                } else {
                    Some(Instant::now() + node.ready_timeout)
                };
                let restarts = self.shared.lock().nodes[index].restarts;
                self.set_state(index, |s| {
                    s.state = NodeState::Starting;
                    s.pid = Some(pid);
                });
                self.emit(Event::Spawned {
                    node: name,
                    pid,
                    restarts,
                });
                if immediate {
                    self.mark_ready(index);
                }
            }
            Err(message) => {
                self.emit(Event::SpawnFailed {
                    node: name,
                    message: message.clone(),
                });
                self.after_exit(index, ExitKind::NotStarted(message));
            }
        }
    }

    fn check_ready(&mut self, index: usize, now: Instant) {
        if let Some(path) = &self.rt[index].ready_path {
            if path.exists() {
                self.mark_ready(index);
                return;
            }
        }
        if self.rt[index].ready_deadline.is_some_and(|t| t <= now) {
            let name = self.plan.nodes[index].name.clone();
            self.rt[index].ready_deadline = None;
            self.rt[index].ready_path = None;
            self.rt[index].start_failed = true;
            self.emit(Event::ReadyTimeout { node: name });
            if let Some(slot) = &self.rt[index].proc {
                let _ = slot.signal(libc::SIGKILL, true);
            }
        }
    }

    fn mark_ready(&mut self, index: usize) {
        self.rt[index].ready_deadline = None;
        self.rt[index].ready_path = None;
        self.set_state(index, |s| {
            s.state = NodeState::Running;
            s.was_ready = true;
        });
        self.emit(Event::Ready {
            node: self.plan.nodes[index].name.clone(),
        });
    }

    fn on_child(&mut self, msg: ChildMsg) {
        match msg {
            ChildMsg::Line {
                index,
                generation,
                stream,
                line,
            } => {
                let name = &self.plan.nodes[index].name;
                if self.options.print_output {
                    let _ = match stream {
                        Stream::Stdout => writeln!(std::io::stdout(), "[{name}] {line}"),
                        Stream::Stderr => writeln!(std::io::stderr(), "[{name}] {line}"),
                    };
                }
                let matches_ready = generation == self.rt[index].generation
                    && self.rt[index].ready_deadline.is_some()
                    && matches!(&self.plan.nodes[index].ready, ReadyCondition::LogLine(s) if line.contains(s.as_str()));
                self.emit(Event::Output {
                    node: name.clone(),
                    stream,
                    line,
                });
                if matches_ready && self.state_of(index) == NodeState::Starting {
                    self.mark_ready(index);
                }
            }
            ChildMsg::Exited {
                index,
                generation,
                exit,
            } => {
                if generation != self.rt[index].generation {
                    return;
                }
                self.rt[index].proc = None;
                self.rt[index].ready_deadline = None;
                self.rt[index].ready_path = None;
                self.set_state(index, |s| {
                    s.pid = None;
                    s.last_exit = Some(exit.clone());
                });
                self.clean_stale();
                let exit = if self.rt[index].start_failed {
                    ExitKind::NotStarted(format!("not ready within the ready timeout ({exit})"))
                } else {
                    exit
                };
                self.after_exit(index, exit);
            }
        }
    }

    /// Applies the restart policy after a process ended (or failed to start).
    fn after_exit(&mut self, index: usize, exit: ExitKind) {
        let node = &self.plan.nodes[index];
        let name = node.name.clone();
        let restart = node.restart.clone();
        if self.stop.is_some() {
            self.set_state(index, |s| s.state = NodeState::Exited);
            return;
        }
        let wants = match restart.policy {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => !exit.success(),
            RestartPolicy::Always => true,
        };
        if !wants {
            self.set_state(index, |s| {
                s.state = NodeState::Exited;
                s.last_exit = Some(exit.clone());
            });
            self.emit(Event::Exited {
                node: name,
                exit: exit.clone(),
                restart_in: None,
            });
            self.check_required_final(index, exit, false);
            return;
        }
        let now = Instant::now();
        let rt = &mut self.rt[index];
        while rt
            .restart_times
            .front()
            .is_some_and(|&t| now.duration_since(t) > restart.window)
        {
            rt.restart_times.pop_front();
        }
        let recent = rt.restart_times.len() as u32;
        if recent >= restart.max_restarts {
            self.set_state(index, |s| {
                s.state = NodeState::Failed;
                s.last_exit = Some(exit.clone());
            });
            self.emit(Event::Exited {
                node: name.clone(),
                exit: exit.clone(),
                restart_in: None,
            });
            self.emit(Event::GaveUp {
                node: name,
                restarts_in_window: recent,
            });
            self.check_required_final(index, exit, true);
            return;
        }
        let delay = restart.delay_after(recent);
        rt.restart_at = Some(now + delay);
        self.set_state(index, |s| {
            s.state = NodeState::Backoff;
            s.last_exit = Some(exit.clone());
        });
        self.emit(Event::Exited {
            node: name,
            exit,
            restart_in: Some(delay),
        });
    }

    fn check_required_final(&mut self, index: usize, exit: ExitKind, gave_up: bool) {
        if self.plan.nodes[index].required && self.stop.is_none() {
            self.stop = Some(StopReason::RequiredNodeStopped {
                node: self.plan.nodes[index].name.clone(),
                exit,
                gave_up,
            });
        }
    }

    fn live(&self) -> Vec<usize> {
        (0..self.rt.len())
            .filter(|&i| self.rt[i].proc.is_some())
            .collect()
    }

    /// SIGINT → grace → SIGTERM → grace → SIGKILL to every live node's group; reaps all.
    /// Returns nodes that survived even SIGKILL's reap limit.
    fn shutdown(&mut self, rx: &Receiver<Msg>) -> Vec<String> {
        for rt in &mut self.rt {
            rt.restart_at = None;
            rt.ready_deadline = None;
            rt.ready_path = None;
        }
        for index in 0..self.rt.len() {
            let state = self.state_of(index);
            if self.rt[index].proc.is_some() {
                self.set_state(index, |s| s.state = NodeState::Stopping);
            } else if matches!(state, NodeState::Waiting | NodeState::Backoff) {
                self.set_state(index, |s| s.state = NodeState::Exited);
            }
        }
        let steps = [
            (libc::SIGINT, self.plan.sigint_grace),
            (libc::SIGTERM, self.plan.sigterm_grace),
            (libc::SIGKILL, KILL_REAP_LIMIT),
        ];
        for (signal, grace) in steps {
            let live = self.live();
            if live.is_empty() {
                break;
            }
            let nodes = live
                .iter()
                .map(|&i| self.plan.nodes[i].name.clone())
                .collect();
            self.emit(Event::Escalate { signal, nodes });
            for &i in &live {
                if let Some(slot) = &self.rt[i].proc {
                    let _ = slot.signal(signal, true);
                }
            }
            let deadline = Instant::now() + grace;
            while !self.live().is_empty() {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                match rx.recv_timeout(deadline - now) {
                    Ok(Msg::Child(m)) => self.on_child(m),
                    Ok(Msg::Shutdown) => {}
                    Err(_) => break,
                }
            }
        }
        let stuck: Vec<String> = self
            .live()
            .iter()
            .map(|&i| self.plan.nodes[i].name.clone())
            .collect();
        for &i in &self.live() {
            self.set_state(i, |s| s.state = NodeState::Failed);
        }
        stuck
    }
}

/// A node's rendered arguments, environment and ready path.
struct Rendered {
    args: Vec<String>,
    env: Vec<(String, String)>,
    ready_path: Option<String>,
}

fn render_node(
    node: &crate::plan::NodePlan,
    vars: &Vars<'_>,
) -> Result<Rendered, crate::error::Problem> {
    let args = node
        .args
        .iter()
        .map(|a| template::render(a, vars))
        .collect::<Result<Vec<_>, _>>()?;
    let env = node
        .env
        .iter()
        .map(|(k, v)| Ok((k.clone(), template::render(v, vars)?)))
        .collect::<Result<Vec<_>, crate::error::Problem>>()?;
    let ready_path = match &node.ready {
        ReadyCondition::FileExists(p) => Some(template::render(p, vars)?),
        _ => None,
    };
    Ok(Rendered {
        args,
        env,
        ready_path,
    })
}

fn describe(event: &Event) -> Option<String> {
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
