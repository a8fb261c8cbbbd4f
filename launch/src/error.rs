//! Typed errors: reading and validating a graph file ([`PlanError`]), running it
//! ([`StartError`], [`ControlError`]).

use std::fmt;
use std::path::PathBuf;

/// Where in the graph file something is: 1-based line and column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Location {
    pub line: usize,
    pub column: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.column)
    }
}

/// What is wrong with one field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Problem {
    /// The TOML itself is malformed, or a value has the wrong type / an unknown field or variant
    /// (the message is toml's / serde's).
    #[error("{0}")]
    Syntax(String),
    #[error("node name {0:?} must be non-empty and use only ASCII letters, digits, '-' and '_'")]
    BadNodeName(String),
    #[error("duplicate node name (first defined at line {first_line})")]
    DuplicateNode { first_line: usize },
    #[error(
        "executable {name:?} not found (searched: {})",
        display_paths(searched)
    )]
    ExecutableNotFound {
        name: String,
        searched: Vec<PathBuf>,
    },
    #[error("{path:?} is not an executable file")]
    NotExecutable { path: PathBuf },
    #[error("unknown node {0:?}")]
    UnknownNode(String),
    #[error("node depends on itself")]
    SelfDependency,
    #[error("start-order cycle: {}", .0.join(" -> "))]
    Cycle(Vec<String>),
    #[error("dangling input {0:?}: no node lists it in `outputs` and [graph] external_inputs does not name it")]
    DanglingInput(String),
    #[error("{0}")]
    Invalid(String),
    #[error("unknown placeholder {{{0}}} (known: {{prefix}}, {{node}}, {{graph_dir}}, {{graph}}; write {{{{ and }}}} for literal braces)")]
    UnknownPlaceholder(String),
    #[error("unbalanced brace in {0:?} (write {{{{ and }}}} for literal braces)")]
    UnbalancedBrace(String),
}

fn display_paths(paths: &[PathBuf]) -> String {
    if paths.is_empty() {
        return "nothing".into();
    }
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// One error in a graph file, naming the node (if any) and the field.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidationError {
    /// The node's name; `None` for `[graph]` and whole-file errors.
    pub node: Option<String>,
    /// The field, e.g. `restart` or `ready.timeout_s`; empty when the error is about the file.
    pub field: String,
    pub location: Option<Location>,
    pub problem: Problem,
}

impl fmt::Display for ValidationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(loc) = self.location {
            write!(f, "{loc}: ")?;
        }
        if let Some(node) = &self.node {
            write!(f, "node {node:?}: ")?;
        }
        if !self.field.is_empty() {
            write!(f, "field {:?}: ", self.field)?;
        }
        write!(f, "{}", self.problem)
    }
}

/// Why a graph file could not be turned into a [`crate::Plan`].
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    // Causes are part of the messages, not also `source()`s: {:#} would print them twice.
    #[error("cannot read graph file {path:?}: {cause}")]
    Read {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// Every problem found in the file (validation does not stop at the first).
    #[error("invalid graph file {origin}:\n{}", list(errors))]
    Invalid {
        origin: String,
        errors: Vec<ValidationError>,
    },
}

impl PlanError {
    /// The individual problems (empty for read errors).
    pub fn errors(&self) -> &[ValidationError] {
        match self {
            PlanError::Read { .. } => &[],
            PlanError::Invalid { errors, .. } => errors,
        }
    }
}

fn list(errors: &[ValidationError]) -> String {
    errors
        .iter()
        .map(|e| format!("  {e}"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Why a graph could not be started.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(
        "cannot list iceoryx2 nodes under prefix {prefix:?} to clean stale resources: {message}"
    )]
    StaleCleanup { prefix: String, message: String },
    #[error("invalid iceoryx2 prefix {0:?}")]
    BadPrefix(String),
    #[error("cannot start the supervisor thread: {0}")]
    Thread(std::io::Error),
}

/// Why a control request on a running graph failed.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum ControlError {
    #[error("no node named {0:?} in this graph")]
    UnknownNode(String),
    #[error("node {0:?} has no live process")]
    NotRunning(String),
    #[error("cannot signal node {node:?}: {message}")]
    Signal { node: String, message: String },
}

/// Why [`crate::RunningGraph::wait_ready`] returned without every node ready.
#[derive(Debug, thiserror::Error)]
pub enum WaitError {
    #[error("graph not ready in time; waiting on: {}", not_ready.join(", "))]
    Timeout { not_ready: Vec<String> },
    #[error("graph stopped before it was ready: {:?}", .0.reason)]
    Stopped(Box<crate::Outcome>),
}
