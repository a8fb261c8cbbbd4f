//! A [`Timeline`] as Chrome trace-event JSON (the "JSON Object Format"), which ui.perfetto.dev
//! and chrome://tracing open: `X` slices, `s`/`t`/`f` flow events bound to their slices, `C`
//! counters, `M` metadata naming each process and thread. Times are CLOCK_MONOTONIC
//! microseconds, as the file's `otherData.clock` says.

use serde_json::{json, Value};

use crate::timeline::{Lane, Timeline};

/// The thread id of a process's transport row: above any Linux pid (at most 2^22), so it never
/// collides with a real thread.
pub const TRANSPORT_TID_BASE: u64 = 1 << 23;

fn tid(pid: u32, lane: Lane) -> u64 {
    match lane {
        Lane::Stage => pid as u64,
        Lane::Transport => TRANSPORT_TID_BASE + pid as u64,
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// The trace document; `source` says where the stamps came from (`demo`, a recording's path).
pub fn trace_json(t: &Timeline, source: &str) -> Value {
    let mut meta = Vec::new();
    for (i, tr) in t.tracks.iter().enumerate() {
        let pid = tr.pid;
        meta.push(json!({"ph": "M", "name": "process_name", "pid": pid, "tid": pid, "args": {"name": tr.name}}));
        meta.push(json!({"ph": "M", "name": "process_sort_index", "pid": pid, "tid": pid, "args": {"sort_index": i}}));
        meta.push(json!({"ph": "M", "name": "thread_name", "pid": pid, "tid": pid, "args": {"name": "stage"}}));
        meta.push(json!({"ph": "M", "name": "thread_name", "pid": pid, "tid": tid(pid, Lane::Transport), "args": {"name": "input (publish → receive)"}}));
        meta.push(json!({"ph": "M", "name": "thread_sort_index", "pid": pid, "tid": tid(pid, Lane::Transport), "args": {"sort_index": 1}}));
    }
    // (ts, order within equal ts, event): slices open before the flow events bound to them,
    // and a longer slice before a shorter one starting at the same time (nesting).
    let mut events: Vec<(u64, u64, Value)> = Vec::new();
    for s in &t.slices {
        let pid = t.tracks[s.track].pid;
        let mut args = json!({"query": s.query});
        if let Some(f) = s.frame {
            args["frame"] = json!(f);
        }
        if let Some(c) = s.compute_ns {
            args["compute_ms"] = json!(c as f64 / 1e6);
        }
        let cat = match s.lane {
            Lane::Stage => "stage",
            Lane::Transport => "transport",
        };
        let dur = s.end_ns - s.start_ns;
        events.push((
            s.start_ns,
            u64::MAX / 2 - dur.min(u64::MAX / 4),
            json!({"ph": "X", "name": s.name, "cat": cat, "pid": pid, "tid": tid(pid, s.lane),
                   "ts": us(s.start_ns), "dur": us(dur), "args": args}),
        ));
    }
    for f in &t.flows {
        let n = f.slices.len();
        for (k, &si) in f.slices.iter().enumerate() {
            let s = &t.slices[si];
            let pid = t.tracks[s.track].pid;
            let ph = match k {
                0 => "s",
                _ if k + 1 == n => "f",
                _ => "t",
            };
            // At the slice's start, which its binding encloses.
            let mut e = json!({"ph": ph, "name": f.name, "cat": f.name, "id": f.id, "pid": pid,
                               "tid": tid(pid, s.lane), "ts": us(s.start_ns)});
            if ph != "s" {
                e["bp"] = json!("e");
            }
            events.push((s.start_ns, u64::MAX - 1, e));
        }
    }
    for c in &t.counters {
        let pid = t.tracks[c.track].pid;
        events.push((
            c.t_ns,
            u64::MAX,
            json!({"ph": "C", "name": c.name, "pid": pid, "tid": pid, "ts": us(c.t_ns),
                   "args": {"value": c.value}}),
        ));
    }
    events.sort_by_key(|e| (e.0, e.1));
    let mut all = meta;
    all.extend(events.into_iter().map(|e| e.2));
    json!({
        "traceEvents": all,
        "displayTimeUnit": "ms",
        "otherData": {
            "clock": "CLOCK_MONOTONIC",
            "clock_note": "every process of one host stamps CLOCK_MONOTONIC; ts are its microseconds",
            "host": hostname(),
            "source": source,
            "frames": t.frames.len(),
            "tool": concat!("sketchgrasp ", env!("CARGO_PKG_VERSION")),
        }
    })
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}
