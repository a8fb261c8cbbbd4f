//! What a run leaves on disk (iceoryx2's management segment, shared memory, node and service
//! files), how the last process removes it, and where a sample's memory lives.

use iceoryx2::prelude::*;

use crate::{config_for_prefix, RuntimeError};

/// Removes what outlives every process of a run: iceoryx2 keeps one persistent node-counter
/// segment per prefix. Call only after all of the run's processes have exited.
pub fn remove_run_leftovers(prefix: &str) -> Result<(), RuntimeError> {
    let config = config_for_prefix(prefix)?;
    sketchgrasp_launch::remove_invisible_nodes(prefix);
    // SAFETY: the caller guarantees that no process of this prefix is still running, which is
    // the one requirement of removing the global management segment.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }.map_err(
        |e| RuntimeError::Io {
            service: prefix.to_string(),
            what: "removing the run's management segment",
            detail: format!("{e:?}"),
        },
    )?;
    Ok(())
}

/// [`remove_run_leftovers`] for a process that joined a run (a recorder, a replayer): removes
/// the management segment only when no node of the prefix is alive (dead ones are cleaned
/// first), so the last process of a run leaves nothing behind. Returns whether it removed it.
pub fn remove_run_leftovers_if_unused(prefix: &str) -> Result<bool, RuntimeError> {
    let config = config_for_prefix(prefix)?;
    let mut alive = 0usize;
    let listed = Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => {
                if view.try_remove_stale_resources().is_err() {
                    alive += 1; // not cleaned: treat as in use
                }
            }
            _ => alive += 1,
        }
        CallbackProgression::Continue
    });
    if listed.is_err() || alive > 0 {
        return Ok(false);
    }
    remove_run_leftovers(prefix)?;
    Ok(true)
}

/// Files of a run still on disk: shared memory in `/dev/shm` and iceoryx2's node and service
/// directories, matched by the run's prefix. Empty after a clean shutdown.
pub fn run_leftovers(prefix: &str) -> Vec<std::path::PathBuf> {
    let root = std::path::PathBuf::from(Config::default().global.root_path().to_string());
    let mut dirs = vec![std::path::PathBuf::from("/dev/shm"), root.clone()];
    for sub in ["nodes", "services"] {
        dirs.push(root.join(sub));
    }
    let mut found = Vec::new();
    let mut stack = dirs;
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with(prefix) || name.contains(prefix) {
                found.push(path.clone());
            }
            if path.is_dir() && !dir.starts_with("/dev/shm") {
                stack.push(path);
            }
        }
    }
    found
}

/// Where a pointer lives: the path of the mapping in `/proc/self/maps` that contains it (the
/// shared-memory file for a sample read in place; `None` for anonymous memory such as the heap).
/// This is how the detector proves it reads Fc where the image encoder wrote it.
pub fn mapping_of(ptr: *const u8) -> Option<String> {
    let addr = ptr as usize;
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    for line in maps.lines() {
        let mut parts = line.split_whitespace();
        let range = parts.next()?;
        let (lo, hi) = range.split_once('-')?;
        let (lo, hi) = (
            usize::from_str_radix(lo, 16).ok()?,
            usize::from_str_radix(hi, 16).ok()?,
        );
        if (lo..hi).contains(&addr) {
            let path = parts.nth(4).map(str::to_string);
            return path.filter(|p| !p.is_empty());
        }
    }
    None
}
