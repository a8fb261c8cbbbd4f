//! The bridges' pings: each pings its peers ten times a second and answers their
//! pings at once; a pong gives one round trip for that peer's clock offset ([`crate::clock`]) and
//! names the instance of the peer's bridge that answered. [`Health`] turns the answers into log
//! lines: a peer silent for a while, back again, or restarted.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use sketchgrasp_service_runtime::now_ns;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::check_host;
use crate::clock::{Estimator, Offset, RoundTrip};

/// Clock pings per second to each peer.
pub(crate) const PING_EVERY: Duration = Duration::from_millis(100);

fn ping_key(graph: &str, to: &str) -> String {
    format!("sketchgrasp/{graph}/clock/{to}/ping")
}
fn pong_key(graph: &str, to: &str, from: &str) -> String {
    format!("sketchgrasp/{graph}/clock/{to}/pong/{from}")
}

/// The clock offset and the last answer of each peer, shared by the bridge's threads.
#[derive(Default)]
pub(crate) struct Peer {
    estimator: Estimator,
    last_answer: Option<Instant>,
    /// The instance of the peer's bridge that answers (new after each restart), and how many
    /// times it changed.
    instance: Option<u64>,
    restarts: u64,
}

pub(crate) type Peers = Arc<Mutex<BTreeMap<String, Peer>>>;

pub(crate) fn offset_of(peers: &Peers, host: &str) -> Option<Offset> {
    peers.lock().ok()?.get(host)?.estimator.offset()
}

/// Pings every peer and answers their pings; each pong updates that peer's estimate.
pub(crate) fn start_clock(
    session: &zenoh::Session,
    args: &crate::Args,
    peers: Peers,
) -> anyhow::Result<ClockTasks> {
    let graph = args.graph.clone();
    let host = args.host.clone();
    // Tells this bridge from its predecessor after a restart.
    let instance = now_ns() ^ (u64::from(std::process::id()) << 40);
    // Answer pings at once, in the callback: the answer's stamp is the whole measurement.
    let answerer = {
        let (session, graph, host) = (session.clone(), graph.clone(), host.clone());
        session
            .clone()
            .declare_subscriber(ping_key(&graph, &host))
            .callback(move |sample| {
                let now = now_ns();
                if let Some((seq, t0, from)) = parse_ping(&sample.payload().to_bytes()) {
                    let mut pong = Vec::with_capacity(PONG_LEN);
                    pong.extend_from_slice(b"SGQ1");
                    pong.extend_from_slice(&seq.to_le_bytes());
                    pong.extend_from_slice(&t0.to_le_bytes());
                    pong.extend_from_slice(&now.to_le_bytes());
                    pong.extend_from_slice(&instance.to_le_bytes());
                    let _ = session.put(pong_key(&graph, &from, &host), pong).wait();
                }
            })
            .wait()
            .map_err(|e| anyhow!("answering clock pings: {e}"))?
    };
    let mut listeners = Vec::new();
    for peer in &args.peers {
        let (peers, peer_name) = (peers.clone(), peer.clone());
        let sub = session
            .declare_subscriber(pong_key(&graph, &host, peer))
            .callback(move |sample| {
                let t1 = now_ns();
                if let Some((t0, peer, instance)) = parse_pong(&sample.payload().to_bytes()) {
                    if let Ok(mut all) = peers.lock() {
                        let p = all.entry(peer_name.clone()).or_default();
                        p.estimator.add(RoundTrip { t0, peer, t1 });
                        p.last_answer = Some(Instant::now());
                        if p.instance.is_some_and(|i| i != instance) {
                            p.restarts += 1;
                        }
                        p.instance = Some(instance);
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow!("listening for pongs from {peer}: {e}"))?;
        listeners.push(sub);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let pinger = {
        let (session, stop, peer_names) = (session.clone(), stop.clone(), args.peers.clone());
        std::thread::Builder::new()
            .name("bridge-clock".into())
            .spawn(move || {
                let mut seq = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    for p in &peer_names {
                        let mut ping = Vec::with_capacity(20 + host.len());
                        ping.extend_from_slice(b"SGP1");
                        ping.extend_from_slice(&seq.to_le_bytes());
                        ping.extend_from_slice(&now_ns().to_le_bytes());
                        ping.extend_from_slice(host.as_bytes());
                        // Dropped, not queued, while the link is down: a stale ping measures
                        // nothing.
                        let _ = session
                            .put(ping_key(&graph, p), ping)
                            .congestion_control(CongestionControl::Drop)
                            .wait();
                    }
                    seq += 1;
                    std::thread::sleep(PING_EVERY);
                }
            })
            .context("starting the clock thread")?
    };
    Ok(ClockTasks {
        _answerer: answerer,
        _listeners: listeners,
        stop,
        pinger: Some(pinger),
    })
}

/// The clock's subscribers and thread; dropping it stops them.
pub(crate) struct ClockTasks {
    _answerer: zenoh::pubsub::Subscriber<()>,
    _listeners: Vec<zenoh::pubsub::Subscriber<()>>,
    stop: Arc<AtomicBool>,
    pinger: Option<std::thread::JoinHandle<()>>,
}

impl Drop for ClockTasks {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.pinger.take() {
            let _ = t.join();
        }
    }
}

/// `SGP1 | seq u64 | t0 u64 | host name`; `None` for anything else.
fn parse_ping(b: &[u8]) -> Option<(u64, u64, String)> {
    if b.len() < 20 || &b[..4] != b"SGP1" {
        return None;
    }
    let seq = u64::from_le_bytes(b[4..12].try_into().ok()?);
    let t0 = u64::from_le_bytes(b[12..20].try_into().ok()?);
    let from = std::str::from_utf8(&b[20..]).ok()?;
    check_host(from).ok()?;
    Some((seq, t0, from.to_string()))
}

const PONG_LEN: usize = 36;

/// `SGQ1 | seq u64 | t0 u64 | peer's time u64 | peer's instance u64` as `(t0, peer's time,
/// instance)`.
fn parse_pong(b: &[u8]) -> Option<(u64, u64, u64)> {
    if b.len() != PONG_LEN || &b[..4] != b"SGQ1" {
        return None;
    }
    let word = |at: usize| b[at..at + 8].try_into().ok().map(u64::from_le_bytes);
    Some((word(12)?, word(20)?, word(28)?))
}

/// Which peers answer, and the log lines when that changes.
pub(crate) struct Health {
    lost_after: Duration,
    /// Per peer: `Some(since)` while lost (or never heard from), `None` while answering.
    lost_since: BTreeMap<String, Option<Instant>>,
    heard: BTreeMap<String, bool>,
    /// Restarts of each peer's bridge already logged.
    restarts: BTreeMap<String, u64>,
}

impl Health {
    pub(crate) fn new(peers: &[String], lost_after: Duration) -> Self {
        let now = Instant::now();
        Health {
            lost_after,
            lost_since: peers.iter().map(|p| (p.clone(), Some(now))).collect(),
            heard: peers.iter().map(|p| (p.clone(), false)).collect(),
            restarts: peers.iter().map(|p| (p.clone(), 0)).collect(),
        }
    }

    pub(crate) fn all_answered(&self) -> bool {
        self.heard.values().all(|h| *h)
    }

    pub(crate) fn summary(&self, peers: &Peers) -> String {
        let mut parts = Vec::new();
        for p in self.lost_since.keys() {
            match offset_of(peers, p) {
                Some(o) => parts.push(format!(
                    "host {p} answers, clock offset {:+.3} ms ± {:.3} ms ({} pings)",
                    o.offset_ns as f64 / 1e6,
                    o.uncertainty_ns as f64 / 1e6,
                    o.samples
                )),
                None => parts.push(format!("host {p}: no answer yet")),
            }
        }
        parts.join("; ")
    }

    pub(crate) fn check(&mut self, peers: &Peers) -> Vec<String> {
        let now = Instant::now();
        let answers: BTreeMap<String, (Option<Instant>, u64)> = match peers.lock() {
            Ok(all) => all
                .iter()
                .map(|(k, v)| (k.clone(), (v.last_answer, v.restarts)))
                .collect(),
            Err(_) => return vec![],
        };
        let mut lines = Vec::new();
        for (peer, logged) in &mut self.restarts {
            let now_seen = answers.get(peer).map_or(0, |a| a.1);
            if now_seen > *logged {
                *logged = now_seen;
                lines.push(format!(
                    "host {peer}: its bridge restarted (a new instance answers); its topics flow again"
                ));
            }
        }
        for (peer, lost) in &mut self.lost_since {
            let last = answers.get(peer).and_then(|a| a.0);
            let fresh = last.is_some_and(|t| now.duration_since(t) < self.lost_after);
            match (*lost, fresh) {
                (None, false) => {
                    *lost = Some(last.unwrap_or(now));
                    lines.push(format!(
                        "host {peer}: no answer for {:.1} s (link down or its bridge gone); its topics wait",
                        self.lost_after.as_secs_f64()
                    ));
                }
                (Some(since), true) => {
                    *lost = None;
                    let first = !self.heard[peer];
                    self.heard.insert(peer.clone(), true);
                    if !first {
                        lines.push(format!(
                            "host {peer}: answering again after {:.1} s",
                            now.duration_since(since).as_secs_f64()
                        ));
                    }
                }
                _ => {}
            }
        }
        lines
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pings_and_pongs_parse_and_garbage_does_not() {
        let mut ping = b"SGP1".to_vec();
        ping.extend_from_slice(&5u64.to_le_bytes());
        ping.extend_from_slice(&77u64.to_le_bytes());
        ping.extend_from_slice(b"host-b");
        assert_eq!(parse_ping(&ping), Some((5, 77, "host-b".into())));
        ping.extend_from_slice(b"/x");
        assert_eq!(
            parse_ping(&ping),
            None,
            "a host name that is no key segment"
        );
        assert_eq!(parse_ping(b"SGP1"), None);
        let mut pong = b"SGQ1".to_vec();
        for v in [1u64, 2, 3, 4] {
            pong.extend_from_slice(&v.to_le_bytes());
        }
        assert_eq!(parse_pong(&pong), Some((2, 3, 4)));
        assert_eq!(parse_pong(&pong[..PONG_LEN - 1]), None);
    }
}
