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
pub mod wire;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use sketchgrasp_ipc_types::{names, SketchQuery};
use sketchgrasp_service_runtime::{log, now_ns, CommonArgs, Flow, Input, Output, Runtime, Wake};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use clock::{Estimator, Offset, RoundTrip};

/// Clock pings per second to each peer.
const PING_EVERY: Duration = Duration::from_millis(100);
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

/// How a topic's payload is laid out, for the ports and the size checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Bytes,
    Floats,
    Query,
}

/// The topics a bridge can carry, with their shared-memory names.
fn topic(name: &str) -> anyhow::Result<(&'static str, Kind)> {
    let kind = match name {
        names::CAMERA_FRAME => Kind::Bytes,
        names::IMAGE_FEATURES | names::SKETCH_FEATURES => Kind::Floats,
        names::SKETCH_QUERY => Kind::Query,
        other if names::ALL.contains(&other) => {
            bail!("topic {other} cannot cross hosts (the bridge carries camera/frame, sketch/query, sketch/features and image/features); keep its publisher and subscribers on one host")
        }
        other => bail!("unknown topic {other:?}"),
    };
    let name = names::ALL
        .into_iter()
        .find(|n| *n == name)
        .expect("checked above");
    Ok((name, kind))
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
fn ping_key(graph: &str, to: &str) -> String {
    format!("sketchgrasp/{graph}/clock/{to}/ping")
}
fn pong_key(graph: &str, to: &str, from: &str) -> String {
    format!("sketchgrasp/{graph}/clock/{to}/pong/{from}")
}

/// The token in `path`: one line, at least 16 characters of `[A-Za-z0-9+/=_-]`, in a file only
/// its owner can read.
pub fn read_token(path: &Path) -> anyhow::Result<String> {
    use std::os::unix::fs::PermissionsExt;
    let meta = std::fs::metadata(path)
        .with_context(|| format!("the link's token file {}", path.display()))?;
    if meta.permissions().mode() & 0o077 != 0 {
        bail!(
            "the link's token file {} is readable by others (mode {:o}): chmod 600 it",
            path.display(),
            meta.permissions().mode() & 0o777
        );
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the link's token file {}", path.display()))?;
    let token = text.trim();
    let ok = token.len() >= 16
        && token
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"+/=_-".contains(&b));
    if !ok {
        bail!(
            "the link's token file {} must hold one token of 16 or more characters of [A-Za-z0-9+/=_-]",
            path.display()
        );
    }
    Ok(token.to_string())
}

fn zenoh_config(args: &Args, dictionary: &Path) -> anyhow::Result<zenoh::Config> {
    let token = read_token(&args.token_file)?;
    let mut config = zenoh::Config::default();
    let json = |v: &Vec<String>| serde_json_list(v);
    let set = |c: &mut zenoh::Config, key: &str, value: &str| {
        c.insert_json5(key, value)
            .map_err(|e| anyhow!("zenoh config {key} = {value}: {e}"))
    };
    set(&mut config, "mode", "\"peer\"")?;
    // Only the endpoints named: no multicast discovery of whatever else is on the network.
    set(&mut config, "scouting/multicast/enabled", "false")?;
    set(&mut config, "listen/endpoints", &json(&args.listen))?;
    set(&mut config, "connect/endpoints", &json(&args.connect))?;
    // Start at once and keep dialling in the background (no timeout, no exit on failure),
    // quickly: a peer started later, restarted, or behind a restored link is found within
    // half a second.
    set(&mut config, "connect/timeout_ms", "-1")?;
    set(&mut config, "connect/exit_on_failure", "false")?;
    // Every host proves the token when it dials, and checks it when dialled.
    let auth = format!(
        "{{ user: \"sketchgrasp\", password: \"{token}\", dictionary_file: {} }}",
        serde_json_list(&[dictionary.display().to_string()])
            .trim_start_matches('[')
            .trim_end_matches(']')
    );
    set(&mut config, "transport/auth/usrpwd", &auth)?;
    set(
        &mut config,
        "connect/retry",
        "{ period_init_ms: 100, period_max_ms: 500, period_increase_factor: 1.5 }",
    )?;
    Ok(config)
}

/// A JSON list of strings (endpoints hold no quotes or backslashes; refused if they do).
fn serde_json_list(v: &[String]) -> String {
    let items: Vec<String> = v
        .iter()
        .filter(|s| !s.contains(['"', '\\']))
        .map(|s| format!("\"{s}\""))
        .collect();
    format!("[{}]", items.join(","))
}

/// The user-password dictionary Zenoh reads at start: removed on drop.
struct Dictionary(PathBuf);

impl Dictionary {
    fn write(node: &str, token: &str) -> anyhow::Result<Self> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let path = std::env::temp_dir().join(format!(
            "sketchgrasp-bridge-{node}-{}.auth",
            std::process::id()
        ));
        let _ = std::fs::remove_file(&path);
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        writeln!(f, "sketchgrasp:{token}")?;
        Ok(Dictionary(path))
    }
}

impl Drop for Dictionary {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The clock offset and the last answer of each peer, shared by the bridge's threads.
#[derive(Default)]
struct Peer {
    estimator: Estimator,
    last_answer: Option<Instant>,
    /// The instance of the peer's bridge that answers (new after each restart), and how many
    /// times it changed.
    instance: Option<u64>,
    restarts: u64,
}

type Peers = Arc<Mutex<BTreeMap<String, Peer>>>;

fn offset_of(peers: &Peers, host: &str) -> Option<Offset> {
    peers.lock().ok()?.get(host)?.estimator.offset()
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
    let dictionary = Dictionary::write(&me, &read_token(&args.token_file)?)?;
    let config = zenoh_config(&args, &dictionary.0)?;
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

/// The subscriber side of an outgoing topic.
enum OutPort {
    Bytes(Input<[u8]>),
    Floats(Input<[f32]>),
    Query(Input<SketchQuery>),
}

impl OutPort {
    fn open(rt: &Runtime, name: &'static str, kind: Kind) -> anyhow::Result<Self> {
        Ok(match kind {
            Kind::Bytes => OutPort::Bytes(rt.slice_input(name)?),
            Kind::Floats => OutPort::Floats(rt.slice_input(name)?),
            Kind::Query => OutPort::Query(rt.input(name)?),
        })
    }

    fn attach(&self) -> sketchgrasp_service_runtime::Attach<'_> {
        match self {
            OutPort::Bytes(i) => i.wait(),
            OutPort::Floats(i) => i.wait(),
            OutPort::Query(i) => i.wait(),
        }
    }

    fn service(&self) -> &'static str {
        match self {
            OutPort::Bytes(i) => i.service,
            OutPort::Floats(i) => i.service,
            OutPort::Query(i) => i.service,
        }
    }

    /// Sends every waiting sample over the link, oldest first.
    fn forward(&self, publisher: &zenoh::pubsub::Publisher<'_>) -> anyhow::Result<()> {
        let put = |frame: Vec<u8>| {
            publisher
                .put(frame)
                .wait()
                .map_err(|e| anyhow!("zenoh put: {e}"))
        };
        macro_rules! drain {
            ($input:expr, $bytes:expr) => {
                while let Some(s) = $input
                    .subscriber
                    .receive()
                    .map_err(|e| anyhow!("receive: {e:?}"))?
                {
                    put(wire::encode(s.user_header(), $bytes(s.payload())))?;
                }
            };
        }
        match self {
            OutPort::Bytes(i) => drain!(i, std::convert::identity::<&[u8]>),
            OutPort::Floats(i) => drain!(i, f32_bytes),
            OutPort::Query(i) => drain!(i, query_bytes),
        }
        Ok(())
    }
}

fn f32_bytes(p: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding; the bytes are only read.
    unsafe { std::slice::from_raw_parts(p.as_ptr().cast::<u8>(), std::mem::size_of_val(p)) }
}

fn query_bytes(q: &SketchQuery) -> &[u8] {
    // SAFETY: SketchQuery is repr(C) plain data; the bytes are only read.
    unsafe {
        std::slice::from_raw_parts(
            (q as *const SketchQuery).cast::<u8>(),
            std::mem::size_of::<SketchQuery>(),
        )
    }
}

/// The publisher side of an incoming topic; slice publishers are made at the first frame's
/// size (and made again if a later frame is larger).
enum InPort {
    Bytes(Option<(Output<[u8]>, usize)>),
    Floats(Option<(Output<[f32]>, usize)>),
    Query(Output<SketchQuery>),
}

impl InPort {
    fn open(rt: &Runtime, name: &'static str, kind: Kind) -> anyhow::Result<Self> {
        Ok(match kind {
            Kind::Bytes => InPort::Bytes(None),
            Kind::Floats => InPort::Floats(None),
            Kind::Query => InPort::Query(rt.output(name)?),
        })
    }

    fn elem(&self) -> usize {
        match self {
            InPort::Bytes(_) => 1,
            InPort::Floats(_) => 4,
            InPort::Query(_) => std::mem::size_of::<SketchQuery>(),
        }
    }

    fn publish(
        &mut self,
        rt: &Runtime,
        name: &'static str,
        header: sketchgrasp_ipc_types::Header,
        payload: &[u8],
    ) -> anyhow::Result<()> {
        macro_rules! slice {
            ($slot:expr, $elem:ty) => {{
                let n = payload.len() / std::mem::size_of::<$elem>();
                if $slot.as_ref().is_none_or(|(_, cap)| *cap < n) {
                    *$slot = None;
                    *$slot = Some((rt.slice_output::<$elem>(name, n)?, n));
                }
                let (out, _) = $slot.as_ref().expect("made above");
                let mut sample = out
                    .publisher
                    .loan_slice_uninit(n)
                    .map_err(|e| anyhow!("loan: {e:?}"))?;
                // SAFETY: the slot holds n elements; exactly n × size bytes are copied in, so
                // every element is written before assume_init.
                let mut sample = unsafe {
                    std::ptr::copy_nonoverlapping(
                        payload.as_ptr(),
                        sample.payload_mut().as_mut_ptr().cast::<u8>(),
                        payload.len(),
                    );
                    sample.assume_init()
                };
                *sample.user_header_mut() = header;
                sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
                out.notify()?;
            }};
        }
        match self {
            InPort::Bytes(slot) => slice!(slot, u8),
            InPort::Floats(slot) => slice!(slot, f32),
            InPort::Query(out) => {
                if payload.len() != std::mem::size_of::<SketchQuery>() {
                    bail!("a query of {} bytes (expected one)", payload.len());
                }
                // SAFETY: exactly one SketchQuery's bytes, read unaligned; every bit pattern
                // is a valid SketchQuery (integers, floats, bytes; the sketch encoder checks
                // the counts of every query it reads).
                let query = unsafe { std::ptr::read_unaligned(payload.as_ptr().cast()) };
                let mut sample = out
                    .publisher
                    .loan_uninit()
                    .map_err(|e| anyhow!("loan: {e:?}"))?
                    .write_payload(query);
                *sample.user_header_mut() = header;
                sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
                out.notify()?;
            }
        }
        Ok(())
    }
}

/// The inbound thread: frames from the link, checked, put on this host's clock, published.
fn publish_inbound(
    prefix: &str,
    node: &str,
    ins: &[((&'static str, Kind), String)],
    peers: &Peers,
    stop: &AtomicBool,
    frames: &mpsc::Receiver<(usize, Vec<u8>)>,
) {
    let setup = || -> anyhow::Result<(Runtime, Vec<InPort>)> {
        let rt = Runtime::new(prefix, node)?;
        let ports = ins
            .iter()
            .map(|((name, kind), _)| InPort::open(&rt, name, *kind))
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok((rt, ports))
    };
    let (rt, mut ports) = match setup() {
        Ok(v) => v,
        Err(e) => {
            log!(node, "error: {e:#}; nothing is published from the link");
            return;
        }
    };
    let mut refused = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let Ok((i, frame)) = frames.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let ((name, _), from) = &ins[i];
        let port = &mut ports[i];
        let result = wire::decode(&frame, port.elem())
            .map_err(anyhow::Error::from)
            .and_then(|(mut header, payload)| {
                // Without an estimate yet the stamps stay on the sender's clock; the first
                // pong comes within a round trip of the link being up.
                if let Some(o) = offset_of(peers, from) {
                    wire::to_local_clock(&mut header, o.offset_ns);
                }
                port.publish(&rt, name, header, payload)
            });
        if let Err(e) = result {
            refused += 1;
            log!(
                node,
                "{name} from host {from}: dropped ({e:#}); {refused} so far"
            );
        }
    }
}

/// Pings every peer and answers their pings; each pong updates that peer's estimate.
fn start_clock(session: &zenoh::Session, args: &Args, peers: Peers) -> anyhow::Result<ClockTasks> {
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
struct ClockTasks {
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
struct Health {
    lost_after: Duration,
    /// Per peer: `Some(since)` while lost (or never heard from), `None` while answering.
    lost_since: BTreeMap<String, Option<Instant>>,
    heard: BTreeMap<String, bool>,
    /// Restarts of each peer's bridge already logged.
    restarts: BTreeMap<String, u64>,
}

impl Health {
    fn new(peers: &[String], lost_after: Duration) -> Self {
        let now = Instant::now();
        Health {
            lost_after,
            lost_since: peers.iter().map(|p| (p.clone(), Some(now))).collect(),
            heard: peers.iter().map(|p| (p.clone(), false)).collect(),
            restarts: peers.iter().map(|p| (p.clone(), 0)).collect(),
        }
    }

    fn all_answered(&self) -> bool {
        self.heard.values().all(|h| *h)
    }

    fn summary(&self, peers: &Peers) -> String {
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

    fn check(&mut self, peers: &Peers) -> Vec<String> {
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
    fn only_the_streamed_topics_cross_and_others_are_named() {
        assert_eq!(topic("camera/frame").unwrap().1, Kind::Bytes);
        assert_eq!(topic("image/features").unwrap().1, Kind::Floats);
        assert_eq!(topic("sketch/query").unwrap().1, Kind::Query);
        let e = topic("grasp/outcome").unwrap_err().to_string();
        assert!(e.contains("grasp/outcome cannot cross hosts"), "{e}");
        assert!(topic("nope")
            .unwrap_err()
            .to_string()
            .contains("unknown topic"));
    }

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

    #[test]
    fn a_token_file_is_checked_before_use() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("sgtoken{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("t");
        let write = |text: &str, mode: u32| {
            std::fs::write(&file, text).unwrap();
            std::fs::set_permissions(&file, std::fs::Permissions::from_mode(mode)).unwrap();
        };
        write("abcdefghijklmnop0123\n", 0o600);
        assert_eq!(read_token(&file).unwrap(), "abcdefghijklmnop0123");
        write("abcdefghijklmnop0123\n", 0o644);
        assert!(read_token(&file)
            .unwrap_err()
            .to_string()
            .contains("chmod 600"));
        write("short", 0o600);
        assert!(read_token(&file)
            .unwrap_err()
            .to_string()
            .contains("16 or more"));
        write("abcdefghijklmnop\"0123", 0o600);
        assert!(read_token(&file).is_err(), "a quote would break the config");
        assert!(read_token(&dir.join("missing")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn host_names_are_checked() {
        assert!(check_host("robot-pc_2").is_ok());
        for bad in ["", "a/b", "a b", &"x".repeat(33)] {
            assert!(check_host(bad).is_err(), "{bad:?}");
        }
    }
}
