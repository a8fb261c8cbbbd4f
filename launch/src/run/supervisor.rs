//! The supervisor thread: per-node runtime state, the message loop with its timers, and shutdown.

use std::collections::VecDeque;
use std::io::Write;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::describe::describe;
use super::{
    Event, LaunchOptions, Msg, NodeState, NodeStatus, Outcome, Shared, StopReason,
    FILE_READY_RECHECK,
};
use crate::plan::Plan;
use crate::process::ProcSlot;
use crate::shm::{self, StaleReport};

/// How long to wait for SIGKILLed processes to be reaped before reporting them as stuck.
const KILL_REAP_LIMIT: Duration = Duration::from_secs(10);

pub(super) struct NodeRt {
    pub(super) generation: u64,
    pub(super) proc: Option<Arc<ProcSlot>>,
    /// Start times of restarts inside the current window.
    pub(super) restart_times: VecDeque<Instant>,
    pub(super) restart_at: Option<Instant>,
    pub(super) ready_deadline: Option<Instant>,
    pub(super) ready_path: Option<std::path::PathBuf>,
    /// Killed for missing the ready timeout: counts as a failure whatever the exit code.
    pub(super) start_failed: bool,
}

pub(super) struct Supervisor {
    pub(super) plan: Plan,
    pub(super) prefix: String,
    pub(super) graph_dir: String,
    pub(super) options: LaunchOptions,
    pub(super) shared: Arc<Shared>,
    pub(super) tx: Sender<Msg>,
    pub(super) rt: Vec<NodeRt>,
    pub(super) stop: Option<StopReason>,
}

impl Supervisor {
    pub(super) fn new(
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

    pub(super) fn emit(&self, event: Event) {
        if self.options.print_events {
            if let Some(line) = describe(&event) {
                let _ = writeln!(std::io::stderr(), "[launch] {line}");
            }
        }
        let mut state = self.shared.lock();
        state.subscribers.retain(|s| s.send(event.clone()).is_ok());
    }

    pub(super) fn set_state(&self, index: usize, f: impl FnOnce(&mut NodeStatus)) {
        let mut state = self.shared.lock();
        f(&mut state.nodes[index]);
        state.procs[index] = self.rt[index].proc.clone();
        drop(state);
        self.shared.changed.notify_all();
    }

    pub(super) fn state_of(&self, index: usize) -> NodeState {
        self.shared.lock().nodes[index].state.clone()
    }

    pub(super) fn stale_cleaned(&self, report: StaleReport) {
        if report.cleaned > 0 || report.failed > 0 {
            self.emit(Event::StaleCleaned { report });
        }
    }

    pub(super) fn clean_stale(&self) {
        if self.plan.clean_stale_shm {
            // A failure to list is not fatal mid-run; the next exit or run tries again.
            if let Ok(report) = shm::clean_stale_resources(&self.prefix) {
                self.stale_cleaned(report);
            }
        }
    }

    pub(super) fn run(&mut self, rx: Receiver<Msg>) {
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
