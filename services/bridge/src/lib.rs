//! The cross-host bridge: one process per host of a graph split across machines
//! (`sketchgrasp launch FILE --host NAME` adds it). It carries the topics that leave this host to
//! the others over Zenoh, and publishes the topics that come from them into this host's shared
//! memory, in that order: the sample, then the wake on its event service, so a subscriber never
//! wakes to an empty queue. Topics that stay on a host never pass through it.
//!
//! Each host keeps its own CLOCK_MONOTONIC. The bridges ping each other ten times a second; the
//! shortest recent round trip gives each peer's clock offset and its uncertainty
//! ([`clock`]), and every header that arrives is moved onto this host's clock
//! ([`wire::to_local_clock`]) before it is published, so the latency table, the trace and the
//! recordings on this host read one clock. The pings are also the link's health: a peer that
//! has not answered for `--lost-after-ms` is logged as lost, and logged again when it is back.
//!
//! Zenoh keys, under `sketchgrasp/GRAPH/`: `data/TOPIC` (a [`wire`] frame),
//! `clock/HOST/ping` (to HOST) and `clock/HOST/pong/PEER` (from PEER to HOST).

pub mod clock;
mod link;
mod ports;
mod token;
pub mod wire;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, bail, Context};
use sketchgrasp_service_runtime::{log, CommonArgs, Flow, Runtime, Wake};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use link::{start_clock, Health, Peer, Peers, PING_EVERY};
use ports::{publish_inbound, topic, OutPort};
pub use token::read_token;
use token::Dictionary;

/// How many frames from the link may wait for the publishing thread.
const INBOX: usize = 64;
#[derive(clap::Parser, Debug, Clone)]
#[command(
    name = "sketchgrasp-bridge",
    about = "Carries a graph's cross-host topics over Zenoh"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The graph's name: the Zenoh key space of this graph.
    #[arg(long)]
    pub graph: String,
    /// This host's name in the graph file.
    #[arg(long)]
    pub host: String,
    /// Hosts this one exchanges topics with (pinged for the clock offset and the link's health).
    #[arg(long = "peer", required = true)]
    pub peers: Vec<String>,
    /// Zenoh endpoint to listen on (`tcp/10.0.0.1:7447`), repeatable.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoint of a peer to connect to (`tcp/10.0.0.1:7447`), repeatable; retried until
    /// it answers, and again after the link drops.
    #[arg(long)]
    pub connect: Vec<String>,
    /// A topic published on this host that another host reads, repeatable.
    #[arg(long = "out")]
    pub outs: Vec<String>,
    /// `TOPIC@HOST`: a topic published on HOST that this host reads, repeatable.
    #[arg(long = "in")]
    pub ins: Vec<String>,
    /// The link's shared secret: a file (mode 0600, 16+ characters) holding the same token on
    /// every host. A peer that dials in without it is refused (Zenoh user-password auth).
    #[arg(long)]
    pub token_file: PathBuf,
    /// A peer that has not answered a ping for this long is logged as lost.
    #[arg(long, default_value_t = 1000)]
    pub lost_after_ms: u64,
}

/// Host names become Zenoh key segments and node names.
fn check_host(name: &str) -> anyhow::Result<()> {
    let ok = !name.is_empty()
        && name.len() <= 32
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if !ok {
        bail!("host name {name:?}: 1-32 of [A-Za-z0-9_-]");
    }
    Ok(())
}

fn data_key(graph: &str, topic: &str) -> String {
    format!("sketchgrasp/{graph}/data/{topic}")
}

fn zenoh_config(args: &Args, token: &str, dictionary: &Path) -> anyhow::Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: serde_json::Value| {
        let value = value.to_string();
        c.insert_json5(key, &value)
            .map_err(|e| anyhow!("zenoh config {key} = {value}: {e}"))
    };
    use serde_json::json;
    set(&mut config, "mode", json!("peer"))?;
    // Only the endpoints named: no multicast discovery of whatever else is on the network.
    set(&mut config, "scouting/multicast/enabled", json!(false))?;
    set(&mut config, "listen/endpoints", json!(args.listen))?;
    set(&mut config, "connect/endpoints", json!(args.connect))?;
    // Start at once and keep dialling in the background (no timeout, no exit on failure),
    // quickly: a peer started later, restarted, or behind a restored link is found within
    // half a second.
    set(&mut config, "connect/timeout_ms", json!(-1))?;
    set(&mut config, "connect/exit_on_failure", json!(false))?;
    // Every host proves the token when it dials, and checks it when dialled.
    let auth = json!({
        "user": "sketchgrasp",
        "password": token,
        "dictionary_file": dictionary.display().to_string(),
    });
    set(&mut config, "transport/auth/usrpwd", auth)?;
    let retry = json!({"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5});
    set(&mut config, "connect/retry", retry)?;
    Ok(config)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let me = args.common.node_name("bridge").to_string();
    check_host(&args.host)?;
    for p in &args.peers {
        check_host(p)?;
    }
    let outs = args
        .outs
        .iter()
        .map(|t| topic(t))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let ins = args
        .ins
        .iter()
        .map(|spec| {
            let (t, host) = spec
                .split_once('@')
                .ok_or_else(|| anyhow!("--in {spec:?}: expected TOPIC@HOST"))?;
            check_host(host)?;
            if !args.peers.iter().any(|p| p == host) {
                bail!("--in {spec}: host {host} is not a --peer");
            }
            Ok((topic(t)?, host.to_string()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;

    // Zenoh reads the accepted credentials from a file: one line, only ours, gone at exit.
    let token = read_token(&args.token_file)?;
    let dictionary = Dictionary::write(&me, &token)?;
    let config = zenoh_config(&args, &token, &dictionary.0)?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;
    drop(dictionary);
    log!(
        me,
        "host {}: zenoh {} listening on {:?}, connecting to {:?}",
        args.host,
        session.zid(),
        args.listen,
        args.connect
    );
    let peers: Peers = Arc::new(Mutex::new(
        args.peers
            .iter()
            .map(|p| (p.clone(), Peer::default()))
            .collect(),
    ));
    let stop = Arc::new(AtomicBool::new(false));
    let _clock = start_clock(&session, &args, peers.clone())?;

    // Frames from the link go to a thread with its own node: the zenoh callbacks never touch
    // shared memory, and this thread's loop never waits on the network.
    let (inbox, frames) = mpsc::sync_channel::<(usize, Vec<u8>)>(INBOX);
    let mut subscribers = Vec::new();
    for (i, ((name, _), _)) in ins.iter().enumerate() {
        let inbox = inbox.clone();
        let sub = session
            .declare_subscriber(data_key(&args.graph, name))
            .callback(move |sample| {
                let _ = inbox.send((i, sample.payload().to_bytes().into_owned()));
            })
            .wait()
            .map_err(|e| anyhow!("subscribing to {name} on the link: {e}"))?;
        subscribers.push(sub);
    }
    drop(inbox);
    let inbound = {
        let (prefix, node) = (args.common.prefix.clone(), format!("{me}-in"));
        let (ins, peers, stop) = (ins.clone(), peers.clone(), stop.clone());
        std::thread::Builder::new()
            .name("bridge-in".into())
            .spawn(move || publish_inbound(&prefix, &node, &ins, &peers, &stop, &frames))
            .context("starting the inbound thread")?
    };

    let rt = Runtime::new(&args.common.prefix, &me)?;
    let mut ports = Vec::new();
    for (name, kind) in &outs {
        let publisher = session
            .declare_publisher(data_key(&args.graph, name))
            // Lossless: a query or a frame is never dropped on a full queue; while the link is
            // down the forwarding waits, and resumes when it is back.
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow!("declaring {name} on the link: {e}"))?;
        ports.push((OutPort::open(&rt, name, *kind)?, publisher));
    }
    let attachments: Vec<_> = ports.iter().map(|(p, _)| p.attach()).collect();
    let mut health = Health::new(&args.peers, Duration::from_millis(args.lost_after_ms));
    let mut announced = false;
    let exit = rt.run(&attachments, Some(PING_EVERY), |wake| {
        match wake {
            Wake::Input(i) => {
                let (port, publisher) = &ports[i];
                if let Err(e) = port.forward(publisher) {
                    log!(me, "forwarding {}: {e:#}", port.service());
                }
            }
            Wake::Tick => {
                for line in health.check(&peers) {
                    log!(me, "{line}");
                }
                if !announced && health.all_answered() {
                    announced = true;
                    log!(me, "bridge ready: {}", health.summary(&peers));
                }
            }
            _ => {}
        }
        Flow::Continue
    })?;
    log!(me, "stopping ({exit:?})");
    stop.store(true, Ordering::Relaxed);
    drop(subscribers);
    let _ = inbound.join();
    let _ = session.close().wait();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_names_are_checked() {
        assert!(check_host("robot-pc_2").is_ok());
        for bad in ["", "a/b", "a b", &"x".repeat(33)] {
            assert!(check_host(bad).is_err(), "{bad:?}");
        }
    }
}
