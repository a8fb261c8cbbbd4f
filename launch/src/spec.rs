//! The graph file as written: serde structs with `deny_unknown_fields`, no semantics yet.
//!
//! Everything here is exactly what the TOML says; defaults, path resolution and consistency
//! checks happen in [`crate::plan`], so these structs stay a faithful picture of the file.

use std::collections::BTreeMap;

use serde::Deserialize;

/// The whole launch file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphFile {
    /// The `[graph]` table.
    #[serde(default)]
    pub graph: GraphSpec,
    /// The `[[node]]` array, in file order.
    #[serde(default, rename = "node")]
    pub nodes: Vec<NodeSpec>,
    /// The `[hosts.NAME]` tables: where each host's bridge listens and connects (a graph whose
    /// nodes name a `host`; see [`crate::hosts`]).
    #[serde(default)]
    pub hosts: BTreeMap<String, HostSpec>,
    /// The `[bridge]` table: the link's token file and how to start the cross-host bridge.
    pub bridge: Option<BridgeSpec>,
}

/// One `[hosts.NAME]` table: the Zenoh endpoints of that host's bridge.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostSpec {
    /// Endpoints this host's bridge listens on (`tcp/10.0.0.1:7447`).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints of other hosts' bridges that this one dials.
    #[serde(default)]
    pub connect: Vec<String>,
}

/// The `[bridge]` table: the command that starts a bridge; the launcher appends its flags.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeSpec {
    #[serde(default = "default_bridge_executable")]
    pub executable: String,
    /// Default: `["demo", "--service", "bridge", "--"]` (the `sketchgrasp` binary's form).
    pub args: Option<Vec<String>>,
    /// The link's shared secret (a 0600 file, the same token on every host); relative to the
    /// graph file's directory, placeholders allowed.
    pub token_file: String,
}

fn default_bridge_executable() -> String {
    "sketchgrasp".into()
}

/// The `[graph]` table: settings that apply to every node.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphSpec {
    /// A name for logs and for the generated prefix.
    pub name: Option<String>,
    /// iceoryx2 `global.prefix`; absent or `"auto"` generates a unique one per run.
    pub prefix: Option<String>,
    /// Directories searched for bare executable names after the launcher's own directory.
    #[serde(default)]
    pub search_path: Vec<String>,
    /// Services that some process outside this graph publishes.
    #[serde(default)]
    pub external_inputs: Vec<String>,
    /// Seconds between SIGINT and SIGTERM at shutdown.
    pub sigint_grace_s: Option<f64>,
    /// Seconds between SIGTERM and SIGKILL at shutdown.
    pub sigterm_grace_s: Option<f64>,
    /// Remove iceoryx2 resources of dead nodes under the prefix (at start and after each exit).
    pub clean_stale_shm: Option<bool>,
}

/// One `[[node]]` entry.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    pub name: String,
    /// The host this node runs on, in a graph split across machines (`[hosts.NAME]`).
    pub host: Option<String>,
    pub executable: String,
    #[serde(default)]
    pub args: Vec<String>,
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Working directory, relative to the graph file.
    pub cwd: Option<String>,
    pub restart: Option<RestartPolicy>,
    pub restart_delay_s: Option<f64>,
    pub restart_backoff: Option<f64>,
    pub restart_max_delay_s: Option<f64>,
    pub max_restarts: Option<u32>,
    pub restart_window_s: Option<f64>,
    /// When the node exits for good (no restart follows), the whole graph stops.
    #[serde(default)]
    pub required: bool,
    /// Nodes that must be ready before this one starts.
    #[serde(default)]
    pub after: Vec<String>,
    /// Services this node subscribes to (checked against the other nodes' outputs).
    #[serde(default)]
    pub inputs: Vec<String>,
    /// Services this node publishes.
    #[serde(default)]
    pub outputs: Vec<String>,
    pub ready: Option<ReadySpec>,
}

/// When to restart a node that exited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never restart.
    Never,
    /// Restart after a non-zero exit code or death by a signal.
    OnFailure,
    /// Restart after any exit.
    Always,
}

/// The `ready` table of a node. At most one of `file_exists` and `log_line`; neither means the
/// node is ready as soon as its process has started.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReadySpec {
    /// Explicitly ready once the process is started (the default).
    pub process_started: Option<bool>,
    /// Ready once this path exists (relative to the graph file; placeholders allowed).
    pub file_exists: Option<String>,
    /// Ready once a line of the node's stdout or stderr contains this substring.
    pub log_line: Option<String>,
    /// How long to wait for readiness before treating the start as failed.
    pub timeout_s: Option<f64>,
}
