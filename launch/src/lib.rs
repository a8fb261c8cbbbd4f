//! The sketchgrasp launcher: one declarative TOML graph file in, a supervised process graph out
//! (DESIGN §8).
//!
//! Every pipeline process (camera, sketch source, encoders, detector, executor, recorder) is a
//! separate binary talking over iceoryx2 shared memory. This crate reads the graph file, checks
//! all of it before anything starts ([`Plan`]), then spawns the nodes in dependency order,
//! supervises them with restart policies, cleans stale iceoryx2 resources under the graph's
//! prefix, and shuts everything down SIGINT → SIGTERM → SIGKILL ([`Launcher`],
//! [`RunningGraph`]). `sketchgrasp launch FILE.toml` and `sketchgrasp demo` are thin layers over
//! it.
//!
//! Parse, then validate, then act: [`spec`] is the file as written (serde,
//! `deny_unknown_fields`), [`plan`] the validated graph, [`run`] the supervisor.
//!
//! # Graph file format
//!
//! ```toml
//! [graph]
//! name = "demo"                 # letters, digits, '-', '_'; default "graph"
//! prefix = "auto"               # iceoryx2 global.prefix; "auto" (default) = unique per run
//! search_path = ["../target/release"]  # for bare executable names, relative to this file
//! external_inputs = []          # services published outside this graph
//! sigint_grace_s = 5.0          # shutdown: SIGINT, wait this long, then SIGTERM ...
//! sigterm_grace_s = 3.0         # ... wait this long, then SIGKILL
//! clean_stale_shm = true        # remove dead iceoryx2 nodes' resources at start and after exits
//!
//! [[node]]
//! name = "camera"               # unique; letters, digits, '-', '_'
//! executable = "sketchgrasp-camera"  # bare name: launcher's dir, search_path, PATH; or a path
//! args = ["--prefix", "{prefix}", "--name", "{node}"]
//! env = { RUST_LOG = "info" }   # added to the launcher's environment
//! cwd = "."                     # relative to this file (default: this file's directory)
//! restart = "on-failure"        # "never" (default) | "on-failure" | "always"
//! restart_delay_s = 0.5         # first restart delay in a window
//! restart_backoff = 2.0         # each further restart in the window waits this factor longer
//! restart_max_delay_s = 30.0    # cap on the delay
//! max_restarts = 5              # give up after this many restarts ...
//! restart_window_s = 60.0       # ... within this sliding window
//! required = false              # true: when it ends for good, the whole graph stops
//! after = []                    # nodes that must be ready before this one starts
//! inputs = []                   # services it subscribes to, e.g. "sketch/query"
//! outputs = ["camera/frame"]    # services it publishes
//! ready = { log_line = "camera ready", timeout_s = 10.0 }
//! ```
//!
//! `ready` is one of `{ process_started = true }` (the default: ready once spawned),
//! `{ file_exists = "PATH" }` (relative to the file, placeholders allowed) or
//! `{ log_line = "SUBSTRING" }` (a line of the node's stdout or stderr contains it), with an
//! optional `timeout_s` (default 30): a node not ready in time is killed and its start counts
//! as a failure for its restart policy.
//!
//! Placeholders in `args`, `env` values and `ready.file_exists`: `{prefix}`, `{node}`,
//! `{graph}`, `{graph_dir}`; `{{`/`}}` for literal braces (see [`template`]).
//!
//! Checks before anything starts, every one reported with the node, the field and line:column:
//! unknown fields and variants, duplicate or malformed names, executables that cannot be found
//! or are not executable, unknown nodes in `after`, start-order cycles through `after`,
//! dangling inputs (an input no node outputs and `external_inputs` does not list), restart
//! tuning on a `restart = "never"` node, out-of-range delays/backoff/windows, contradictory
//! ready conditions, unknown placeholders. Cycles through *services* are allowed: iceoryx2
//! decouples publishers from subscribers, so they do not deadlock a start; cycles in `after`
//! would, so they are rejected.
//!
//! Restarts: with `n` restarts already inside the window, the next waits
//! `min(restart_delay_s × restart_backoff^n, restart_max_delay_s)`; when `n` reaches
//! `max_restarts` the node is `Failed`. Each node runs in its own process group; when its main
//! process exits, whatever is left in that group is killed, so a restart never duplicates
//! grandchildren. On Linux a node also dies if the launcher itself is killed.
//!
//! # Example
//!
//! ```no_run
//! use std::time::Duration;
//! use sketchgrasp_launch::{Launcher, LaunchOptions, Plan};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let plan = Plan::from_file("launch/demo.toml")?; // all errors at once, nothing started
//! let graph = Launcher::start_with(plan, LaunchOptions::default())?;
//! sketchgrasp_launch::shutdown_on_termination_signals(graph.shutdown_handle())?;
//! graph.wait_ready(Duration::from_secs(30))?;
//! let outcome = graph.wait(); // until Ctrl-C, a required node ends, or every node ended
//! std::process::exit(outcome.exit_code());
//! # }
//! ```

pub mod error;
pub mod hosts;
mod locate;
pub mod netns;
pub mod plan;
mod process;
pub mod run;
pub mod shm;
mod signals;
pub mod spec;
pub mod template;

pub use error::{
    ControlError, Location, PlanError, Problem, StartError, ValidationError, WaitError,
};
pub use plan::{NodePlan, Plan, PlanContext, PrefixChoice, ReadyCondition, RestartPlan};
pub use process::{signal_name, ExitKind, Stream};
pub use run::{
    Event, LaunchOptions, Launcher, NodeState, NodeStatus, Outcome, RunningGraph, ShutdownHandle,
    StopReason,
};
pub use shm::{
    clean_stale_resources, config_for_prefix, remove_invisible_nodes,
    remove_run_leftovers_if_unused, StaleReport,
};
pub use signals::shutdown_on_termination_signals;
pub use spec::RestartPolicy;
