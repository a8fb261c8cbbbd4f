//! The processes of a running graph and what they cost: every iceoryx2 node of the run's prefix
//! names its process id, and `/proc/PID/stat` and `/proc/PID/statm` give its CPU time and
//! resident memory. Reading them costs the graph nothing (no message, no port).

use std::collections::BTreeMap;

use sketchgrasp_service_runtime::iceoryx2::node::NodeView;
use sketchgrasp_service_runtime::iceoryx2::prelude::*;
use sketchgrasp_service_runtime::{config_for_prefix, now_ns, RuntimeError};

/// One live node of the run: its name (the launch file's node name) and its process.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct GraphProcess {
    pub name: String,
    pub pid: u32,
}

/// The live nodes of the run under `prefix`, by name then pid (a process with two nodes is listed
/// twice). Nodes whose details cannot be read are left out.
pub fn graph_processes(prefix: &str) -> Result<Vec<GraphProcess>, RuntimeError> {
    let config = config_for_prefix(prefix)?;
    let mut out = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(view) = state {
            if let Some(d) = view.details() {
                out.push(GraphProcess {
                    name: d.name().as_str().to_string(),
                    pid: view
                        .id()
                        .pid::<ipc::Service>()
                        .map_or(0, |p| p.value() as u32),
                });
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| RuntimeError::Io {
        service: prefix.to_string(),
        what: "listing the run's nodes",
        detail: format!("{e:?}"),
    })?;
    out.retain(|p| p.pid > 0);
    out.sort();
    out.dedup();
    Ok(out)
}

/// CPU time (user + system, ns) and resident set (bytes) of a process; `None` once it is gone.
pub fn read_usage(pid: u32) -> Option<(u64, u64)> {
    read_stat(pid).map(|u| (u.cpu_ns, u.rss_bytes))
}

struct Usage {
    cpu_ns: u64,
    rss_bytes: u64,
    /// Since the process started.
    age_ns: u64,
}

fn read_stat(pid: u32) -> Option<Usage> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name is in parentheses and may hold spaces: fields count from after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of stat(5), 12 and 13 after the name.
    let ticks: u64 = fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
    // starttime, field 22: clock ticks after boot.
    let start: u64 = fields.get(19)?.parse().ok()?;
    let statm = std::fs::read_to_string(format!("/proc/{pid}/statm")).ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let (hz, page) = unsafe {
        (
            libc::sysconf(libc::_SC_CLK_TCK).max(1) as u64,
            libc::sysconf(libc::_SC_PAGESIZE).max(1) as u64,
        )
    };
    let uptime_s: f64 = std::fs::read_to_string("/proc/uptime")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let age_ns = (uptime_s * 1e9) as u64;
    Some(Usage {
        cpu_ns: ticks * 1_000_000_000 / hz,
        rss_bytes: pages * page,
        age_ns: age_ns.saturating_sub(start * 1_000_000_000 / hz),
    })
}

/// One reading of one process: CLOCK_MONOTONIC time, CPU share since the previous reading (100 =
/// one core busy), resident memory.
#[derive(Clone, Debug, PartialEq)]
pub struct ProcSample {
    pub t_ns: u64,
    pub name: String,
    pub pid: u32,
    pub cpu_percent: f64,
    pub rss_bytes: u64,
}

/// How long a node listing is trusted at first, and at most: listing a run's nodes (about 10 ms)
/// costs a hundred times more than reading `/proc`, so the interval doubles while the graph
/// stays the same, and starts over when one of its processes is gone.
const RELIST_FIRST_NS: u64 = 500_000_000;
const RELIST_MAX_NS: u64 = 16_000_000_000;

/// Turns successive readings into CPU shares: keeps each pid's last CPU time, and the run's node
/// list (see [`RELIST_FIRST_NS`]).
#[derive(Default)]
pub struct Sampler {
    last: BTreeMap<u32, (u64, u64)>,
    procs: Vec<GraphProcess>,
    listed_ns: u64,
    relist_ns: u64,
}

impl Sampler {
    /// Reads every process of the run once. A process seen for the first time gives its share
    /// since it started; one that died since is forgotten.
    pub fn sample(&mut self, prefix: &str) -> Vec<ProcSample> {
        let t = now_ns();
        if self.listed_ns == 0 || t.saturating_sub(self.listed_ns) > self.relist_ns {
            let procs = graph_processes(prefix).unwrap_or_default();
            self.relist_ns = match procs == self.procs {
                true => (self.relist_ns * 2).clamp(RELIST_FIRST_NS, RELIST_MAX_NS),
                false => RELIST_FIRST_NS,
            };
            self.procs = procs;
            self.listed_ns = t;
        }
        let mut out = Vec::new();
        let mut seen = BTreeMap::new();
        let mut gone = false;
        for p in &self.procs {
            if seen.contains_key(&p.pid) {
                continue; // one process, several nodes: read once, under its first name
            }
            let Some(u) = read_stat(p.pid) else {
                gone = true;
                continue;
            };
            seen.insert(p.pid, (t, u.cpu_ns));
            let (busy, dt) = match self.last.get(&p.pid) {
                Some(&(t0, cpu0)) => (u.cpu_ns.saturating_sub(cpu0), t.saturating_sub(t0)),
                None => (u.cpu_ns, u.age_ns),
            };
            out.push(ProcSample {
                t_ns: t,
                name: p.name.clone(),
                pid: p.pid,
                cpu_percent: 100.0 * busy as f64 / dt.max(1) as f64,
                rss_bytes: u.rss_bytes,
            });
        }
        if gone {
            // List again next time: a restarted stage has a new pid.
            self.listed_ns = 0;
            self.relist_ns = RELIST_FIRST_NS;
        }
        self.last = seen;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_cpu_time_and_memory() {
        let (cpu, rss) = read_usage(std::process::id()).expect("our own /proc entry");
        assert!(rss > 1 << 20, "rss {rss}");
        // Busy for up to 5 s of wall time: the counter (10 ms ticks) must move.
        let start = std::time::Instant::now();
        let mut x = 0u64;
        let moved = loop {
            for i in 0..1_000_000u64 {
                x = std::hint::black_box(x.wrapping_add(i));
            }
            let (now, _) = read_usage(std::process::id()).unwrap();
            if now > cpu {
                break true;
            }
            if start.elapsed().as_secs() >= 5 {
                break false;
            }
        };
        assert!(
            moved,
            "the CPU time of a busy process did not move from {cpu} ns"
        );
        assert!(read_usage(u32::MAX).is_none());
    }
}
