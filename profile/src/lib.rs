//! Per-stage latency profiling of a sketchgrasp graph, from what the messages already carry.
//!
//! Every message header holds one CLOCK_MONOTONIC stamp triple per stage (received, computed,
//! published; `sketchgrasp-ipc-types`), and the executor's `grasp/outcome` carries them all, so
//! one subscriber sees a frame's whole path. This crate turns those headers into:
//!
//! - [`latency`]: stage durations and hop gaps, and the p50/p90/p99/max table (the demo's,
//!   `bench pipeline`'s, `top`'s and `info`'s);
//! - [`procs`]: the run's processes (each iceoryx2 node names its pid) and their CPU% and RSS
//!   from `/proc`;
//! - [`collect`]: a thread beside a running graph gathering outcome headers and `/proc` readings;
//! - [`timeline`]: tracks, slices, flows and counters; [`chrome`] writes them as Chrome
//!   trace-event JSON (ui.perfetto.dev), [`png`] draws a window of them.

pub mod chrome;
pub mod collect;
pub mod latency;
pub mod png;
pub mod procs;
pub mod timeline;

pub use collect::{Collected, Collector, Duty};
pub use timeline::Timeline;

/// Writes the Chrome trace of `c` to `path`; returns the timeline for a summary.
pub fn write_trace(
    c: &Collected,
    source: &str,
    path: &std::path::Path,
) -> Result<Timeline, String> {
    let t = Timeline::build(&c.headers, &c.processes, &c.samples);
    let doc = chrome::trace_json(&t, source);
    let text = serde_json::to_string(&doc).map_err(|e| e.to_string())?;
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(t)
}
