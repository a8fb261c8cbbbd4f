//! One node's lifecycle under the supervisor: start after its `after` nodes, readiness, exit and
//! the restart policy.

use std::io::Write;
use std::time::Instant;

use super::supervisor::Supervisor;
use super::{Event, NodeState, StopReason};
use crate::plan::ReadyCondition;
use crate::process::{self, ChildMsg, ExitKind, SpawnSpec, Stream};
use crate::spec::RestartPolicy;
use crate::template::{self, Vars};

impl Supervisor {
    pub(super) fn maybe_start(&mut self, index: usize) {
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

    pub(super) fn spawn(&mut self, index: usize) {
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

    pub(super) fn check_ready(&mut self, index: usize, now: Instant) {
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

    pub(super) fn on_child(&mut self, msg: ChildMsg) {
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
