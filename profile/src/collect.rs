//! What a trace is made of, gathered beside a running graph: a thread that reads the processes'
//! `/proc` entries every [`SAMPLE_EVERY`], and, when asked, subscribes to `grasp/outcome` (whose
//! header carries every stage's stamps) to keep each frame's header. Nothing is added to the
//! graph's hot path: the stamps are the ones the messages carry anyway.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use sketchgrasp_ipc_types::{names, GraspOutcome, Header};
use sketchgrasp_service_runtime::{now_ns, Flow, Runtime, Wake};

use crate::procs::{GraphProcess, ProcSample, Sampler};

/// How often the processes are read.
pub const SAMPLE_EVERY: Duration = Duration::from_millis(250);

/// What a [`Collector`] gathered.
#[derive(Clone, Debug, Default)]
pub struct Collected {
    pub headers: Vec<Header>,
    pub processes: Vec<GraphProcess>,
    pub samples: Vec<ProcSample>,
    /// Time spent reading `/proc` and listing the nodes (the collector's whole cost beside
    /// draining its subscriber), and over how long.
    pub sampling_ns: u64,
    pub collected_ns: u64,
}

/// The collecting thread; [`Collector::finish`] stops it and returns what it gathered.
pub struct Collector {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<Collected, String>>,
}

/// Tracing in alternate windows, to measure what it costs within one run: windows of `period`
/// from `anchor_ns` (CLOCK_MONOTONIC); even windows sample `/proc`, odd ones do not.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Duty {
    pub anchor_ns: u64,
    pub period: Duration,
}

impl Duty {
    /// Whether `t_ns` lies in a traced window (`None` before the anchor).
    pub fn traced_at(&self, t_ns: u64) -> Option<bool> {
        let since = t_ns.checked_sub(self.anchor_ns)?;
        Some((since / self.period.as_nanos().max(1) as u64).is_multiple_of(2))
    }

    /// Whether `from..=to` lies wholly in a traced window (`Some(true)`), wholly in an untraced
    /// one (`Some(false)`), or spans a switch (`None`).
    pub fn traced_span(&self, from_ns: u64, to_ns: u64) -> Option<bool> {
        let p = self.period.as_nanos().max(1) as u64;
        let window = |t: u64| t.checked_sub(self.anchor_ns).map(|s| s / p);
        match (window(from_ns), window(to_ns)) {
            (Some(a), Some(b)) if a == b => self.traced_at(from_ns),
            _ => None,
        }
    }
}

impl Collector {
    /// Starts collecting for the run under `prefix`. With `outcomes`, the outcome subscriber
    /// exists when this returns (start it before the graph, so no frame is missed).
    pub fn start(prefix: &str, outcomes: bool) -> Result<Self, String> {
        Self::start_with_duty(prefix, outcomes, None)
    }

    /// [`Collector::start`], sampling `/proc` only in the traced windows of `duty` when given.
    pub fn start_with_duty(
        prefix: &str,
        outcomes: bool,
        duty: Option<Duty>,
    ) -> Result<Self, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let run = prefix.to_string();
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            // The ports are not Send: they live on this thread.
            let opened = (|| {
                let rt = Runtime::new(&run, "tracer").map_err(|e| e.to_string())?;
                let input = match outcomes {
                    true => Some(
                        rt.input::<GraspOutcome>(names::GRASP_OUTCOME)
                            .map_err(|e| e.to_string())?,
                    ),
                    false => None,
                };
                Ok::<_, String>((rt, input))
            })();
            let (rt, input) = match opened {
                Ok(v) => {
                    let _ = ready_tx.send(None);
                    v
                }
                Err(e) => {
                    let _ = ready_tx.send(Some(e.clone()));
                    return Err(e);
                }
            };
            let mut got = Collected::default();
            let started = now_ns();
            let mut sampler = Sampler::default();
            let attachments: Vec<_> = input.iter().map(|i| i.wait()).collect();
            let drain = |got: &mut Collected| {
                if let Some(i) = &input {
                    while let Ok(Some(s)) = i.subscriber.receive() {
                        got.headers.push(*s.user_header());
                    }
                }
            };
            rt.run(&attachments, Some(SAMPLE_EVERY), |wake| {
                match wake {
                    Wake::Input(_) => drain(&mut got),
                    Wake::Tick if duty.is_some_and(|d| d.traced_at(now_ns()) != Some(true)) => {}
                    Wake::Tick => {
                        let t0 = now_ns();
                        let s = sampler.sample(&run);
                        for p in &s {
                            let gp = GraphProcess {
                                name: p.name.clone(),
                                pid: p.pid,
                            };
                            if !got.processes.contains(&gp) {
                                got.processes.push(gp);
                            }
                        }
                        got.samples.extend(s);
                        got.sampling_ns += now_ns() - t0;
                    }
                    _ => {}
                }
                if flag.load(Ordering::Relaxed) {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            })
            .map_err(|e| e.to_string())?;
            drain(&mut got);
            got.collected_ns = now_ns() - started;
            let me = std::process::id();
            // The collector's own node is not part of the graph.
            got.processes
                .retain(|p| !(p.pid == me && p.name == "tracer"));
            got.samples.retain(|p| !(p.pid == me && p.name == "tracer"));
            Ok(got)
        });
        match ready_rx.recv() {
            Ok(None) => Ok(Self { stop, thread }),
            Ok(Some(e)) => {
                let _ = thread.join();
                Err(format!("the tracer cannot join the run {prefix:?}: {e}"))
            }
            Err(_) => Err("the tracer thread ended before it started".into()),
        }
    }

    /// Stops (within [`SAMPLE_EVERY`]) and returns what was gathered.
    pub fn finish(self) -> Result<Collected, String> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .map_err(|_| "the tracer thread panicked".to_string())?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duty_windows_alternate_from_the_anchor_and_a_span_across_a_switch_is_neither() {
        let d = Duty {
            anchor_ns: 1_000,
            period: Duration::from_nanos(100),
        };
        assert_eq!(d.traced_at(999), None);
        assert_eq!(d.traced_at(1_000), Some(true));
        assert_eq!(d.traced_at(1_099), Some(true));
        assert_eq!(d.traced_at(1_100), Some(false));
        assert_eq!(d.traced_at(1_250), Some(true));
        assert_eq!(d.traced_span(1_010, 1_090), Some(true));
        assert_eq!(d.traced_span(1_110, 1_190), Some(false));
        assert_eq!(d.traced_span(1_090, 1_110), None);
        assert_eq!(
            d.traced_span(1_010, 1_210),
            None,
            "two windows apart, same parity"
        );
        assert_eq!(d.traced_span(900, 1_010), None);
    }
}
