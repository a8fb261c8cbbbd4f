//! Shared helpers for the supervision tests: graphs of small `sh` scripts in a temp dir.

#![allow(dead_code)]

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use sketchgrasp_launch::{Event, LaunchOptions, Launcher, Plan, PlanContext, RunningGraph};

// The e2e helpers' channel wait (standard library only), shared rather than copied.
#[path = "../../../tests/src/recv.rs"]
mod recv;
use recv::recv_until;

/// Generous: conditions normally hold in milliseconds; this only stops a hung test.
pub const WATCHDOG: Duration = Duration::from_secs(30);

pub struct Harness {
    pub dir: tempfile::TempDir,
}

impl Harness {
    pub fn new() -> Self {
        Harness {
            dir: tempfile::tempdir().expect("temp dir"),
        }
    }

    /// Writes an executable `sh` script named `name`.
    pub fn script(&self, name: &str, body: &str) {
        let path = self.dir.path().join(name);
        std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).expect("write script");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    }

    pub fn plan(&self, text: &str) -> Plan {
        let ctx = PlanContext {
            origin: "test.toml".into(),
            graph_dir: self.dir.path().to_path_buf(),
            launcher_dir: Some(self.dir.path().to_path_buf()),
            path: None,
        };
        Plan::parse(text, &ctx).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Starts `text` quietly under a unique prefix, with an event receiver that sees everything.
    pub fn start(&self, text: &str) -> (RunningGraph, Events) {
        self.start_plan(self.plan(text))
    }

    /// Like [`Harness::start`], for a plan already made.
    pub fn start_plan(&self, plan: Plan) -> (RunningGraph, Events) {
        let (tx, rx) = mpsc::channel();
        let options = LaunchOptions {
            prefix: Some(unique_prefix()),
            events: Some(tx),
            ..LaunchOptions::quiet()
        };
        let graph = Launcher::start_with(plan, options).unwrap_or_else(|e| panic!("{e}"));
        (
            graph,
            Events {
                rx,
                seen: Vec::new(),
            },
        )
    }
}

pub fn unique_prefix() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "sgtest_{}_{}_",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// Events received so far, and a way to wait for the next matching one.
pub struct Events {
    rx: Receiver<Event>,
    pub seen: Vec<Event>,
}

impl Events {
    /// Waits (with the watchdog) until an event matching `pred` arrives; returns it.
    pub fn wait_for(&mut self, what: &str, pred: impl FnMut(&Event) -> bool) -> Event {
        recv_until(&self.rx, &mut self.seen, WATCHDOG, pred).unwrap_or_else(|_| {
            panic!(
                "timed out waiting for {what}; events so far: {:#?}",
                self.seen
            )
        })
    }

    /// Everything until the graph's `Stopped` event.
    pub fn until_stopped(&mut self) -> &[Event] {
        self.wait_for("Stopped", |e| matches!(e, Event::Stopped { .. }));
        &self.seen
    }
}

/// Whether `pid` is gone (no such process, or a zombie that only waits to be reaped).
pub fn process_gone(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        // The state follows the parenthesised command name.
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with('Z')),
    }
}

/// Waits (with the watchdog) until `pid` is gone. Re-checks /proc: an unrelated process's
/// death sends us no notification to wait on.
pub fn wait_gone(pid: u32) -> bool {
    let deadline = Instant::now() + WATCHDOG;
    while Instant::now() < deadline {
        if process_gone(pid) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

pub fn path_str(p: &Path) -> String {
    p.display().to_string()
}
