//! The cross-host bridge: one process per host of a graph split across machines
//! (`sketchgrasp launch FILE --host NAME` adds it). The topics that leave this host cross in
//! iceoryx2's link tunnel over Zenoh ([`tunnel`]): the bridge copies each sample into the topic's
//! link service, the tunnel carries it, and the bridge on the receiving host publishes it on that
//! host's topic, then wakes the subscribers, in that order, so a subscriber never wakes to an
//! empty queue. Topics that stay on a host never pass through it.
//!
//! Each host keeps its own CLOCK_MONOTONIC. The bridges ping each other ten times a second on
//! the same Zenoh session; the shortest recent round trip gives each peer's clock offset and its
//! uncertainty ([`clock`]), and every header that arrives is moved onto this host's clock
//! ([`clock::to_local_clock`]) before it is published, so the latency table, the trace and the
//! recordings on this host read one clock. The pings are also the link's health: a peer that
//! has not answered for `--lost-after-ms` is logged as lost, and logged again when it is back.
//!
//! Zenoh keys: the tunnel's own (`iox2/...`), and under `sketchgrasp/GRAPH/`, `clock/HOST/ping`
//! (to HOST) and `clock/HOST/pong/PEER` (from PEER to HOST).

pub mod clock;
mod peers;
mod ports;
mod token;
mod tunnel;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, bail};
use sketchgrasp_service_runtime::{log, CommonArgs, Flow, Runtime, Wake};
use zenoh::Wait;

use peers::{offset_of, start_clock, Health, Peer, Peers, PING_EVERY};
use ports::{topic, InPort, OutPort};
pub use token::read_token;
use token::Dictionary;
use tunnel::Tunnel;
#[derive(clap::Parser, Debug, Clone)]
#[command(
    name = "sketchgrasp-bridge",
    about = "Carries a graph's cross-host topics in iceoryx2's link tunnel over Zenoh"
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
    // Lossless: the tunnel's frames wait for room in a full queue instead of being dropped
    // (Zenoh's default for a put); while the link is down the forwarding waits, and resumes
    // when it is back.
    let lossless = json!([{
        "key_exprs": ["iox2/v1/channel/**"],
        "config": {"congestion_control": "block"},
    }]);
    set(&mut config, "qos/publication", lossless)?;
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

    // The link services first, then the tunnel, then the clock: the tunnel's first discovery
    // finds the services and opens their channels (declares their Zenoh subscribers) before
    // this bridge answers a ping. A peer is ready once we answer, so nothing it sends after
    // that finds our side of a channel missing.
    let rt = Runtime::new(&args.common.prefix, &me)?;
    let outs = outs
        .iter()
        .map(|(name, kind)| OutPort::open(&rt, name, *kind))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut ins = ins
        .iter()
        .map(|((name, kind), from)| Ok((*name, InPort::open(&rt, name, *kind)?, from.clone())))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut tunnel = Tunnel::open(&session, &args.common.prefix, &format!("{me}-link"), &me)?;
    tunnel.discover();
    let _clock = start_clock(&session, &args, peers.clone())?;
    let (wake, wake_thread) = tunnel.relay_wakes(
        rt.node(),
        &args.common.prefix,
        &format!("{me}/link-wake"),
        stop.clone(),
    )?;

    let mut attachments: Vec<_> = outs.iter().map(OutPort::attach).collect();
    attachments.push(sketchgrasp_service_runtime::Attach {
        listener: &wake,
        deadline: None,
    });
    let mut health = Health::new(&args.peers, Duration::from_millis(args.lost_after_ms));
    let mut announced = false;
    let mut refused = 0u64;
    let mut take_inbound = |tunnel: &mut Tunnel| {
        tunnel.propagate();
        for (name, port, from) in &mut ins {
            let offset = offset_of(&peers, from).map(|o| o.offset_ns);
            if let Err(e) = port.publish(&rt, name, offset) {
                refused += 1;
                log!(
                    me,
                    "{name} from host {from}: dropped ({e:#}); {refused} so far"
                );
            }
        }
    };
    let exit = rt.run(&attachments, Some(PING_EVERY), |wake| {
        match wake {
            Wake::Input(i) if i < outs.len() => {
                if let Err(e) = outs[i].forward() {
                    log!(me, "forwarding {}: {e:#}", outs[i].service());
                }
                tunnel.propagate();
            }
            Wake::Input(_) => {
                take_inbound(&mut tunnel);
                tunnel.discover();
            }
            Wake::Tick => {
                tunnel.discover();
                take_inbound(&mut tunnel);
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
    let _ = wake_thread.join();
    drop(tunnel);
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
