//! Stale iceoryx2 resources: nodes whose process died without cleaning up.
//!
//! iceoryx2 keeps a monitor per node; `Node::list` reports a node as `Dead` when its process
//! is gone, and `try_remove_stale_resources` removes its ports and shared memory, so that a
//! restarted node (or the next run) does not find half-dead publishers under the same names.
//! Only nodes under the graph's prefix (`global.prefix`) are touched.

use iceoryx2::config::Config;
use iceoryx2::node::NodeCleanupFailure;
use iceoryx2::prelude::*;

use crate::error::StartError;

/// What a cleanup pass found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StaleReport {
    /// Nodes whose process is alive.
    pub alive: usize,
    /// Dead nodes whose resources were removed.
    pub cleaned: usize,
    /// Dead nodes that could not be cleaned (permissions, another cleaner, version mismatch).
    pub failed: usize,
}

/// The iceoryx2 config of a graph: the default with `global.prefix` replaced.
pub fn config_for_prefix(prefix: &str) -> Result<Config, StartError> {
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| StartError::BadPrefix(prefix.to_string()))?;
    Ok(config)
}

/// Removes the resources of every dead iceoryx2 node under `prefix`.
pub fn clean_stale_resources(prefix: &str) -> Result<StaleReport, StartError> {
    let config = config_for_prefix(prefix)?;
    let mut report = StaleReport::default();
    Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => match remove(view) {
                Ok(()) => report.cleaned += 1,
                Err(_) => report.failed += 1,
            },
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.failed += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| StartError::StaleCleanup {
        prefix: prefix.to_string(),
        message: e.to_string(),
    })?;
    Ok(report)
}

/// iceoryx2 lets only one thread per process clean at a time and reports the others as
/// `AnotherInstanceIsCleaningUpTheNode`; that section is short, so retry a few times. A node
/// someone else already cleaned is gone, which is what was wanted.
fn remove(view: iceoryx2::node::DeadNodeView<ipc::Service>) -> Result<(), NodeCleanupFailure> {
    let mut pause = std::time::Duration::from_millis(1);
    for _ in 0..8 {
        match view.clone().try_remove_stale_resources() {
            Ok(()) | Err(NodeCleanupFailure::ResourcesAlreadyCleanedUp) => return Ok(()),
            Err(NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode) => {
                std::thread::sleep(pause);
                pause *= 2;
            }
            Err(e) => return Err(e),
        }
    }
    view.try_remove_stale_resources()
}

/// After a run: removes the one file iceoryx2 keeps per prefix beyond every node (the global
/// management segment, `<prefix>…_node…global_mgmt` in /dev/shm) when no node of the prefix is
/// alive any more. Returns whether it removed it. Another process of the prefix (a recorder, a
/// test) that is still running keeps it, and removes it itself when it is the last.
pub fn remove_run_leftovers_if_unused(prefix: &str) -> Result<bool, StartError> {
    let report = clean_stale_resources(prefix)?;
    if report.alive > 0 || report.failed > 0 {
        return Ok(false);
    }
    let config = config_for_prefix(prefix)?;
    remove_invisible_nodes(prefix);
    // SAFETY: no node of this prefix is alive (just listed); a node created between the listing
    // and this call would only see its node counter start again.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }.map_err(|e| {
        StartError::StaleCleanup {
            prefix: prefix.to_string(),
            message: format!("removing the management segment: {e:?}"),
        }
    })
}

/// Removes the files of the prefix's nodes that iceoryx2 can no longer see, and returns how many
/// nodes they were: a node directory without its `.details` file, with that node's monitor
/// files. iceoryx2 lists nodes by their details, so nothing would ever clean these up. Seen after
/// repeated kill -9 under the launcher, where several processes clean the same dead node (ours,
/// and iceoryx2's own cleanup on every node's creation and destruction): one node's monitor and
/// a port tag were left. Call only when no node of the prefix is alive.
pub fn remove_invisible_nodes(prefix: &str) -> usize {
    let config = Config::default();
    let nodes = std::path::PathBuf::from(config.global.root_path().to_string())
        .join(config.global.node.directory.to_string());
    let suffix = config.global.node.static_config_suffix.to_string();
    let mut removed = 0;
    let Ok(dirs) = std::fs::read_dir(&nodes) else {
        return 0;
    };
    for dir in dirs.flatten().filter(|d| d.path().is_dir()) {
        let Ok(entries) = std::fs::read_dir(dir.path()) else {
            continue;
        };
        let ours: Vec<_> = entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
            .collect();
        let visible = ours
            .iter()
            .any(|e| e.file_name().to_string_lossy().ends_with(&suffix));
        if ours.is_empty() || visible {
            continue;
        }
        for e in &ours {
            let _ = std::fs::remove_file(e.path());
        }
        // Emptied: nothing else is in it.
        let _ = std::fs::remove_dir(dir.path());
        let monitor = format!("{prefix}{}", dir.file_name().to_string_lossy());
        if let Ok(files) = std::fs::read_dir(&nodes) {
            for f in files.flatten() {
                if f.file_name().to_string_lossy().starts_with(&monitor) && f.path().is_file() {
                    let _ = std::fs::remove_file(f.path());
                }
            }
        }
        removed += 1;
    }
    if removed > 0 {
        eprintln!(
            "[launch] removed the files of {removed} node(s) of {prefix:?} that iceoryx2 could no longer see"
        );
    }
    removed
}
