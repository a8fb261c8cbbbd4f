//! Validation: a [`GraphFile`] becomes a [`Plan`] or a list of [`ValidationError`]s.
//!
//! Nothing here starts a process. Every check that can be made before spawning is made here, and
//! all failures are collected so that one run of `sketchgrasp launch --check` shows them all.

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::OsString;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::error::{PlanError, Problem, ValidationError};
use crate::locate::Locator;
use crate::spec::{GraphFile, NodeSpec, ReadySpec, RestartPolicy};
use crate::template;

/// Defaults for fields a node may leave out.
pub mod defaults {
    pub const RESTART_DELAY_S: f64 = 0.5;
    pub const RESTART_BACKOFF: f64 = 2.0;
    pub const RESTART_MAX_DELAY_S: f64 = 30.0;
    pub const MAX_RESTARTS: u32 = 5;
    pub const RESTART_WINDOW_S: f64 = 60.0;
    pub const READY_TIMEOUT_S: f64 = 30.0;
    pub const SIGINT_GRACE_S: f64 = 5.0;
    pub const SIGTERM_GRACE_S: f64 = 3.0;
}

/// Where a graph comes from and how bare executable names are resolved.
#[derive(Debug, Clone)]
pub struct PlanContext {
    /// Shown in error messages (normally the file's path).
    pub origin: String,
    /// Relative paths in the file (executables, `cwd`, `search_path`, ready files) start here.
    pub graph_dir: PathBuf,
    /// Searched first for bare executable names; by default the launcher's own directory.
    pub launcher_dir: Option<PathBuf>,
    /// The `PATH` searched last; by default the process's `PATH`.
    pub path: Option<OsString>,
}

impl PlanContext {
    /// The context for a graph file on disk, searching the running executable's directory
    /// and the process's `PATH`.
    pub fn for_file(path: &Path) -> Self {
        let graph_dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        // Absolute, so that a relative executable does not depend on the child's `cwd`
        // (std leaves it unspecified which directory a relative program is resolved against).
        let graph_dir = std::path::absolute(&graph_dir).unwrap_or(graph_dir);
        PlanContext {
            origin: path.display().to_string(),
            graph_dir,
            launcher_dir: default_launcher_dir(),
            path: std::env::var_os("PATH"),
        }
    }

    /// A context for a graph held in memory, with relative paths starting at `graph_dir`.
    pub fn in_dir(graph_dir: impl Into<PathBuf>) -> Self {
        PlanContext {
            origin: "<graph>".into(),
            graph_dir: graph_dir.into(),
            launcher_dir: default_launcher_dir(),
            path: std::env::var_os("PATH"),
        }
    }
}

/// The running executable's directory; `cargo test` binaries live in `target/<profile>/deps`,
/// so that directory's parent (where the workspace binaries are) is used then.
fn default_launcher_dir() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?;
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir.parent().map(Path::to_path_buf)
    } else {
        Some(dir.to_path_buf())
    }
}

/// How the iceoryx2 prefix is chosen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PrefixChoice {
    /// A fresh prefix per run (`[graph] prefix` absent or `"auto"`).
    Auto,
    /// Exactly this prefix.
    Fixed(String),
}

/// A validated restart policy with its delays.
#[derive(Debug, Clone, PartialEq)]
pub struct RestartPlan {
    pub policy: RestartPolicy,
    /// Delay before the first restart of a window.
    pub delay: Duration,
    /// Each further restart within the window waits `backoff` times longer ...
    pub backoff: f64,
    /// ... but never longer than this.
    pub max_delay: Duration,
    /// Give up after this many restarts within `window`.
    pub max_restarts: u32,
    pub window: Duration,
}

impl RestartPlan {
    /// The delay before a restart when `recent` restarts already happened within the window.
    pub fn delay_after(&self, recent: u32) -> Duration {
        let factor = self.backoff.powi(recent.min(1000) as i32);
        let secs = (self.delay.as_secs_f64() * factor).min(self.max_delay.as_secs_f64());
        Duration::from_secs_f64(secs)
    }
}

/// When a started node counts as ready (its dependents may start).
#[derive(Debug, Clone, PartialEq)]
pub enum ReadyCondition {
    ProcessStarted,
    /// This path (placeholders allowed, relative to the graph directory) exists.
    FileExists(String),
    /// A line of stdout or stderr contains this substring.
    LogLine(String),
}

/// One validated node.
#[derive(Debug, Clone, PartialEq)]
pub struct NodePlan {
    pub name: String,
    /// Resolved, absolute or relative to the current directory, checked executable.
    pub executable: PathBuf,
    /// Arguments, placeholders not yet substituted (see [`crate::template`]).
    pub args: Vec<String>,
    pub env: BTreeMap<String, String>,
    pub cwd: PathBuf,
    pub restart: RestartPlan,
    pub required: bool,
    /// Names of nodes that must be ready first.
    pub after: Vec<String>,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    pub ready: ReadyCondition,
    pub ready_timeout: Duration,
}

/// A validated graph: nothing in it can fail the checks of [`Plan::parse`] any more.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub name: String,
    pub origin: String,
    pub graph_dir: PathBuf,
    pub prefix: PrefixChoice,
    pub sigint_grace: Duration,
    pub sigterm_grace: Duration,
    pub clean_stale_shm: bool,
    pub external_inputs: Vec<String>,
    /// In start order: each node comes after everything in its `after`, ties in file order.
    pub nodes: Vec<NodePlan>,
}

impl Plan {
    /// Reads and validates a graph file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Plan, PlanError> {
        Plan::from_file_for_host(path, None)
    }

    /// Reads and validates a graph file; with `host`, that host's part of a graph split across
    /// machines (see [`crate::hosts`]).
    pub fn from_file_for_host(
        path: impl AsRef<Path>,
        host: Option<&str>,
    ) -> Result<Plan, PlanError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|cause| PlanError::Read {
            path: path.to_path_buf(),
            cause,
        })?;
        Plan::parse_for_host(&text, &PlanContext::for_file(path), host)
    }

    /// Parses and validates graph-file text.
    pub fn parse(text: &str, ctx: &PlanContext) -> Result<Plan, PlanError> {
        Plan::parse_for_host(text, ctx, None)
    }

    /// Parses and validates graph-file text; with `host`, that host's part.
    pub fn parse_for_host(
        text: &str,
        ctx: &PlanContext,
        host: Option<&str>,
    ) -> Result<Plan, PlanError> {
        let locator = Locator::new(text);
        let invalid = |errors| PlanError::Invalid {
            origin: ctx.origin.clone(),
            errors,
        };
        let file: GraphFile = match toml::from_str(text) {
            Ok(file) => file,
            Err(err) => return Err(invalid(vec![serde_error(&locator, &err)])),
        };
        let file = crate::hosts::select(file, host).map_err(invalid)?;
        let mut v = Validator {
            locator: &locator,
            errors: Vec::new(),
        };
        match v.plan(file, ctx) {
            Some(plan) if v.errors.is_empty() => Ok(plan),
            _ => Err(invalid(v.errors)),
        }
    }

    /// The node called `name`.
    pub fn node(&self, name: &str) -> Option<&NodePlan> {
        self.nodes.iter().find(|n| n.name == name)
    }
}

/// A toml/serde error, attributed to the node and field its span falls into.
fn serde_error(locator: &Locator<'_>, err: &toml::de::Error) -> ValidationError {
    let mut out = ValidationError {
        node: None,
        field: String::new(),
        location: None,
        problem: Problem::Syntax(err.message().trim().to_string()),
    };
    if let Some(span) = err.span() {
        out.location = Some(locator.location(span.start));
        let hit = locator.hit(span.start);
        out.node = match (hit.node_name, hit.node_index) {
            (Some(name), _) => Some(name),
            (None, Some(index)) => Some(format!("#{}", index + 1)),
            (None, None) => None,
        };
        out.field = hit.field;
    }
    out
}

struct Validator<'a, 'b> {
    locator: &'a Locator<'b>,
    errors: Vec<ValidationError>,
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// iceoryx2 puts the prefix into file names: keep it to a portable file-name alphabet.
pub(crate) fn valid_prefix(prefix: &str) -> bool {
    !prefix.is_empty()
        && prefix.len() <= 64
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.')
}

fn seconds(value: f64, min_exclusive_zero: bool) -> Result<Duration, Problem> {
    if !value.is_finite() || value < 0.0 || (min_exclusive_zero && value == 0.0) {
        let need = if min_exclusive_zero { "> 0" } else { ">= 0" };
        return Err(Problem::Invalid(format!(
            "{value} seconds: must be finite and {need}"
        )));
    }
    Duration::try_from_secs_f64(value)
        .map_err(|e| Problem::Invalid(format!("{value} seconds: {e}")))
}

impl Validator<'_, '_> {
    fn node_err(&mut self, index: usize, name: &str, field: &str, problem: Problem) {
        self.errors.push(ValidationError {
            node: Some(name.to_string()),
            field: field.to_string(),
            location: self.locator.node_field(index, field),
            problem,
        });
    }

    fn graph_err(&mut self, field: &str, problem: Problem) {
        self.errors.push(ValidationError {
            node: None,
            field: format!("graph.{field}"),
            location: self.locator.graph_field(field),
            problem,
        });
    }

    fn plan(&mut self, file: GraphFile, ctx: &PlanContext) -> Option<Plan> {
        let g = file.graph;
        let name = g.name.clone().unwrap_or_else(|| "graph".into());
        if !valid_name(&name) {
            self.graph_err("name", Problem::BadNodeName(name.clone()));
        }
        let prefix = match g.prefix.as_deref() {
            None | Some("auto") => PrefixChoice::Auto,
            Some(p) if valid_prefix(p) => PrefixChoice::Fixed(p.to_string()),
            Some(p) => {
                self.graph_err(
                    "prefix",
                    Problem::Invalid(format!(
                        "{p:?}: use 1-64 ASCII letters, digits, '-', '_' or '.' (or \"auto\")"
                    )),
                );
                PrefixChoice::Auto
            }
        };
        let mut grace = |field: &str, value: Option<f64>, default: f64| {
            seconds(value.unwrap_or(default), true).unwrap_or_else(|p| {
                self.graph_err(field, p);
                Duration::ZERO
            })
        };
        let sigint_grace = grace("sigint_grace_s", g.sigint_grace_s, defaults::SIGINT_GRACE_S);
        let sigterm_grace = grace(
            "sigterm_grace_s",
            g.sigterm_grace_s,
            defaults::SIGTERM_GRACE_S,
        );
        let search_path: Vec<PathBuf> = g
            .search_path
            .iter()
            .map(|p| ctx.graph_dir.join(p))
            .collect();
        for (i, s) in g.external_inputs.iter().enumerate() {
            if s.trim().is_empty() {
                self.graph_err(
                    "external_inputs",
                    Problem::Invalid(format!("entry {} is empty", i + 1)),
                );
            }
        }

        if file.nodes.is_empty() {
            self.errors.push(ValidationError {
                node: None,
                field: "node".into(),
                location: None,
                problem: Problem::Invalid("the graph has no [[node]] entries".into()),
            });
        }
        // Names first: the cross-node checks below need them.
        let mut first_index: BTreeMap<&str, usize> = BTreeMap::new();
        for (index, node) in file.nodes.iter().enumerate() {
            if !valid_name(&node.name) {
                self.node_err(
                    index,
                    &node.name,
                    "name",
                    Problem::BadNodeName(node.name.clone()),
                );
            } else if let Some(&first) = first_index.get(node.name.as_str()) {
                let first_line = self.locator.node_field(first, "name").map_or(0, |l| l.line);
                self.node_err(
                    index,
                    &node.name,
                    "name",
                    Problem::DuplicateNode { first_line },
                );
            } else {
                first_index.insert(&node.name, index);
            }
        }

        let mut nodes = Vec::with_capacity(file.nodes.len());
        for (index, node) in file.nodes.iter().enumerate() {
            if let Some(plan) = self.node(index, node, ctx, &search_path) {
                nodes.push(plan);
            }
        }
        self.after_edges(&file.nodes, &first_index);
        self.dangling_inputs(&file.nodes, &g.external_inputs);
        if !self.errors.is_empty() {
            return None;
        }
        let nodes = start_order(nodes);
        Some(Plan {
            name,
            origin: ctx.origin.clone(),
            graph_dir: ctx.graph_dir.clone(),
            prefix,
            sigint_grace,
            sigterm_grace,
            clean_stale_shm: g.clean_stale_shm.unwrap_or(true),
            external_inputs: g.external_inputs,
            nodes,
        })
    }

    fn node(
        &mut self,
        index: usize,
        node: &NodeSpec,
        ctx: &PlanContext,
        search_path: &[PathBuf],
    ) -> Option<NodePlan> {
        let name = node.name.as_str();
        let errors_before = self.errors.len();

        let executable = match resolve_executable(&node.executable, ctx, search_path) {
            Ok(path) => path,
            Err(problem) => {
                self.node_err(index, name, "executable", problem);
                PathBuf::new()
            }
        };
        for arg in &node.args {
            if let Err(p) = template::check(arg) {
                self.node_err(index, name, "args", p);
            }
        }
        for (key, value) in &node.env {
            if key.is_empty() || key.contains('=') || key.contains('\0') {
                self.node_err(
                    index,
                    name,
                    "env",
                    Problem::Invalid(format!("bad variable name {key:?}")),
                );
            }
            if let Err(p) = template::check(value) {
                self.node_err(index, name, &format!("env.{key}"), p);
            }
        }
        let cwd = match &node.cwd {
            None => ctx.graph_dir.clone(),
            Some(dir) => {
                let path = ctx.graph_dir.join(dir);
                if !path.is_dir() {
                    self.node_err(
                        index,
                        name,
                        "cwd",
                        Problem::Invalid(format!("{path:?} is not a directory")),
                    );
                }
                path
            }
        };
        let restart = self.restart(index, node);
        let (ready, ready_timeout) = self.ready(index, name, node.ready.as_ref());
        for (field, list) in [("inputs", &node.inputs), ("outputs", &node.outputs)] {
            for s in list.iter() {
                if s.trim().is_empty() {
                    self.node_err(
                        index,
                        name,
                        field,
                        Problem::Invalid("empty service name".into()),
                    );
                }
            }
        }
        if self.errors.len() > errors_before {
            return None;
        }
        Some(NodePlan {
            name: name.to_string(),
            executable,
            args: node.args.clone(),
            env: node.env.clone(),
            cwd,
            restart,
            required: node.required,
            after: node.after.clone(),
            inputs: node.inputs.clone(),
            outputs: node.outputs.clone(),
            ready,
            ready_timeout,
        })
    }

    fn restart(&mut self, index: usize, node: &NodeSpec) -> RestartPlan {
        let name = node.name.as_str();
        let policy = node.restart.unwrap_or(RestartPolicy::Never);
        if policy == RestartPolicy::Never {
            // Restart tuning without a restart policy is a mistake, not a no-op.
            let set = [
                ("restart_delay_s", node.restart_delay_s.is_some()),
                ("restart_backoff", node.restart_backoff.is_some()),
                ("restart_max_delay_s", node.restart_max_delay_s.is_some()),
                ("max_restarts", node.max_restarts.is_some()),
                ("restart_window_s", node.restart_window_s.is_some()),
            ];
            for (field, is_set) in set {
                if is_set {
                    self.node_err(
                        index,
                        name,
                        field,
                        Problem::Invalid(
                            "has no effect with restart = \"never\" (set restart = \"on-failure\" or \"always\")"
                                .into(),
                        ),
                    );
                }
            }
        }
        let mut secs = |field: &str, value: Option<f64>, default: f64, positive: bool| {
            seconds(value.unwrap_or(default), positive).unwrap_or_else(|p| {
                self.node_err(index, name, field, p);
                Duration::ZERO
            })
        };
        let delay = secs(
            "restart_delay_s",
            node.restart_delay_s,
            defaults::RESTART_DELAY_S,
            false,
        );
        let max_delay = secs(
            "restart_max_delay_s",
            node.restart_max_delay_s,
            defaults::RESTART_MAX_DELAY_S.max(node.restart_delay_s.unwrap_or(0.0)),
            false,
        );
        let window = secs(
            "restart_window_s",
            node.restart_window_s,
            defaults::RESTART_WINDOW_S,
            true,
        );
        if max_delay < delay {
            self.node_err(
                index,
                name,
                "restart_max_delay_s",
                Problem::Invalid(format!(
                    "{} s is less than restart_delay_s ({} s)",
                    max_delay.as_secs_f64(),
                    delay.as_secs_f64()
                )),
            );
        }
        let backoff = node.restart_backoff.unwrap_or(defaults::RESTART_BACKOFF);
        if !backoff.is_finite() || backoff < 1.0 {
            self.node_err(
                index,
                name,
                "restart_backoff",
                Problem::Invalid(format!(
                    "{backoff}: the backoff factor must be finite and >= 1"
                )),
            );
        }
        let max_restarts = node.max_restarts.unwrap_or(defaults::MAX_RESTARTS);
        if max_restarts == 0 && policy != RestartPolicy::Never {
            self.node_err(
                index,
                name,
                "max_restarts",
                Problem::Invalid("0 forbids every restart: use restart = \"never\" instead".into()),
            );
        }
        RestartPlan {
            policy,
            delay,
            backoff,
            max_delay,
            max_restarts,
            window,
        }
    }

    fn ready(
        &mut self,
        index: usize,
        name: &str,
        ready: Option<&ReadySpec>,
    ) -> (ReadyCondition, Duration) {
        let default_timeout = Duration::from_secs_f64(defaults::READY_TIMEOUT_S);
        let Some(r) = ready else {
            return (ReadyCondition::ProcessStarted, default_timeout);
        };
        let timeout = match r.timeout_s {
            None => default_timeout,
            Some(t) => seconds(t, true).unwrap_or_else(|p| {
                self.node_err(index, name, "ready.timeout_s", p);
                default_timeout
            }),
        };
        let cond = match (r.process_started, &r.file_exists, &r.log_line) {
            (Some(true) | None, None, None) => {
                if r.timeout_s.is_some() {
                    self.node_err(
                        index,
                        name,
                        "ready.timeout_s",
                        Problem::Invalid("has no effect when ready means process_started".into()),
                    );
                }
                ReadyCondition::ProcessStarted
            }
            (Some(false), None, None) => {
                self.node_err(
                    index,
                    name,
                    "ready.process_started",
                    Problem::Invalid("false needs file_exists or log_line instead".into()),
                );
                ReadyCondition::ProcessStarted
            }
            (None | Some(false), Some(path), None) => {
                if path.is_empty() {
                    self.node_err(
                        index,
                        name,
                        "ready.file_exists",
                        Problem::Invalid("empty path".into()),
                    );
                }
                if let Err(p) = template::check(path) {
                    self.node_err(index, name, "ready.file_exists", p);
                }
                ReadyCondition::FileExists(path.clone())
            }
            (None | Some(false), None, Some(line)) => {
                if line.is_empty() {
                    self.node_err(
                        index,
                        name,
                        "ready.log_line",
                        Problem::Invalid("empty substring".into()),
                    );
                }
                ReadyCondition::LogLine(line.clone())
            }
            _ => {
                self.node_err(
                    index,
                    name,
                    "ready",
                    Problem::Invalid("choose one of process_started, file_exists, log_line".into()),
                );
                ReadyCondition::ProcessStarted
            }
        };
        (cond, timeout)
    }

    fn after_edges(&mut self, nodes: &[NodeSpec], index_of: &BTreeMap<&str, usize>) {
        for (index, node) in nodes.iter().enumerate() {
            for dep in &node.after {
                if dep == &node.name {
                    self.node_err(index, &node.name, "after", Problem::SelfDependency);
                } else if !index_of.contains_key(dep.as_str()) {
                    self.node_err(
                        index,
                        &node.name,
                        "after",
                        Problem::UnknownNode(dep.clone()),
                    );
                }
            }
        }
        // Depth-first search over known edges; each cycle is reported once, at the node where
        // the search closed it.
        #[derive(Clone, Copy, PartialEq)]
        enum Mark {
            New,
            Active,
            Done,
        }
        let mut marks = vec![Mark::New; nodes.len()];
        let mut stack: Vec<usize> = Vec::new();
        fn visit(
            v: &mut Validator<'_, '_>,
            at: usize,
            nodes: &[NodeSpec],
            index_of: &BTreeMap<&str, usize>,
            marks: &mut [Mark],
            stack: &mut Vec<usize>,
        ) {
            marks[at] = Mark::Active;
            stack.push(at);
            for dep in &nodes[at].after {
                let Some(&next) = index_of.get(dep.as_str()) else {
                    continue;
                };
                if next == at {
                    continue;
                }
                match marks[next] {
                    Mark::New => visit(v, next, nodes, index_of, marks, stack),
                    Mark::Active => {
                        let from = stack.iter().position(|&i| i == next).unwrap_or(0);
                        let mut cycle: Vec<String> = stack[from..]
                            .iter()
                            .map(|&i| nodes[i].name.clone())
                            .collect();
                        cycle.push(nodes[next].name.clone());
                        v.node_err(at, &nodes[at].name, "after", Problem::Cycle(cycle));
                    }
                    Mark::Done => {}
                }
            }
            stack.pop();
            marks[at] = Mark::Done;
        }
        for start in 0..nodes.len() {
            // Only the first node of each name takes part (duplicates are already errors).
            if marks[start] == Mark::New && index_of.get(nodes[start].name.as_str()) == Some(&start)
            {
                visit(self, start, nodes, index_of, &mut marks, &mut stack);
            }
        }
    }

    fn dangling_inputs(&mut self, nodes: &[NodeSpec], external: &[String]) {
        let published: BTreeSet<&str> = nodes
            .iter()
            .flat_map(|n| n.outputs.iter().map(String::as_str))
            .chain(external.iter().map(String::as_str))
            .collect();
        for (index, node) in nodes.iter().enumerate() {
            for input in &node.inputs {
                if !input.trim().is_empty() && !published.contains(input.as_str()) {
                    self.node_err(
                        index,
                        &node.name,
                        "inputs",
                        Problem::DanglingInput(input.clone()),
                    );
                }
            }
        }
    }
}

/// Kahn's algorithm with file order breaking ties; the input is known to be acyclic.
fn start_order(mut pending: Vec<NodePlan>) -> Vec<NodePlan> {
    let mut placed: BTreeSet<String> = BTreeSet::new();
    let mut out = Vec::with_capacity(pending.len());
    while !pending.is_empty() {
        let next = pending
            .iter()
            .position(|n| n.after.iter().all(|d| placed.contains(d)))
            .unwrap_or(0);
        let node = pending.remove(next);
        placed.insert(node.name.clone());
        out.push(node);
    }
    out
}

fn is_executable_file(path: &Path) -> bool {
    path.metadata()
        .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        .unwrap_or(false)
}

/// A name with a `/` is a path (relative to the graph directory); a bare name is looked up in
/// the launcher's directory, then `search_path`, then `PATH`.
fn resolve_executable(
    name: &str,
    ctx: &PlanContext,
    search_path: &[PathBuf],
) -> Result<PathBuf, Problem> {
    if name.is_empty() {
        return Err(Problem::Invalid("empty executable name".into()));
    }
    if name.contains('/') {
        let path = ctx.graph_dir.join(name);
        return if is_executable_file(&path) {
            Ok(path)
        } else if path.exists() {
            Err(Problem::NotExecutable { path })
        } else {
            Err(Problem::ExecutableNotFound {
                name: name.into(),
                searched: vec![path],
            })
        };
    }
    let mut dirs: Vec<PathBuf> = Vec::new();
    dirs.extend(ctx.launcher_dir.iter().cloned());
    dirs.extend(search_path.iter().cloned());
    if let Some(path) = &ctx.path {
        dirs.extend(std::env::split_paths(path).filter(|p| !p.as_os_str().is_empty()));
    }
    for dir in &dirs {
        let candidate = dir.join(name);
        if is_executable_file(&candidate) {
            return Ok(candidate);
        }
    }
    Err(Problem::ExecutableNotFound {
        name: name.into(),
        searched: dirs,
    })
}
