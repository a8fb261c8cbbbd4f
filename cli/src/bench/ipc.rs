//! `sketchgrasp bench ipc`: one hop's latency, iceoryx2 shared memory against a Unix-domain-socket
//! copy of the same bytes, between the same two processes in the same run.
//!
//! This process is the sender; it spawns itself (`bench ipc --peer-prefix ...`, hidden) as the
//! receiver. Per payload size, first the iceoryx2 hop: the sender writes every byte of a loaned
//! sample, stamps CLOCK_MONOTONIC into the user header right before `send()`, and notifies the
//! paired event service; the receiver sleeps in a WaitSet (as the services do), receives, stamps,
//! reads one byte per 4 KiB page (the checksum), and answers with (latency, checksum) over an ack
//! service. Then the socket: the sender stamps before `write_all` of the full payload, the
//! receiver stamps once `read_exact` has copied all of it, and answers the same way. The sender
//! checks every checksum and records the latencies in HDR histograms.

use anyhow::{bail, ensure, Context, Result};
use sketchgrasp_service_runtime::iceoryx2;
use sketchgrasp_service_runtime::iceoryx2::port::listener::Listener;
use sketchgrasp_service_runtime::iceoryx2::port::notifier::Notifier;
use sketchgrasp_service_runtime::iceoryx2::port::publisher::Publisher;
use sketchgrasp_service_runtime::iceoryx2::port::subscriber::Subscriber;
use sketchgrasp_service_runtime::iceoryx2::prelude::*;
use sketchgrasp_service_runtime::{config_for_prefix, now_ns};
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(clap::Args, Clone)]
pub struct Args {
    /// Timed hops per payload size and transport (after 10 untimed warm-up hops).
    #[arg(long, default_value_t = 300)]
    samples: usize,
    /// Write the rows as a JSON array of {"bytes", "ours_p50_us", "ours_p99_us",
    /// "socket_p50_us", "socket_p99_us"} here.
    #[arg(long, value_name = "OUT")]
    json: Option<PathBuf>,
    /// Payload sizes to time, in bytes [default: 64 B, 4 KiB, 64 KiB, 1 MiB, 4 MiB, 16 MiB].
    #[arg(long, value_delimiter = ',')]
    bytes: Vec<usize>,
    /// The hop across two hosts instead, Fc-sized (root only): two network namespaces joined
    /// by a veth pair, each host's bridge over Zenoh, beside the same size in shared memory.
    #[arg(long)]
    across_hosts: bool,
    /// Run as the receiving peer on this iceoryx2 prefix (spawned by the bench itself).
    #[arg(long, hide = true)]
    peer_prefix: Option<String>,
    /// The receiving peer's Unix socket.
    #[arg(long, hide = true)]
    peer_socket: Option<PathBuf>,
}

const SIZES: [usize; 6] = [64, 4 << 10, 64 << 10, 1 << 20, 4 << 20, 16 << 20];
const WARMUP: usize = 10;
/// The longest either side waits for the other before giving up with an error.
const TIMEOUT: Duration = Duration::from_secs(20);
const ACK_SERVICE: &str = "bench/ipc/ack";

type Ipc = ipc::Service;
/// One payload size's sending ports: the publisher and the notifier that wakes the peer.
type DataOut = (Publisher<Ipc, [u8], u64>, Notifier<Ipc>);
/// One payload size's receiving ports.
type DataIn = (Subscriber<Ipc, [u8], u64>, Listener<Ipc>);

fn data_service(bytes: usize) -> String {
    format!("bench/ipc/data/{bytes}")
}

/// The byte the sender writes at `i` in hop `hop`: it changes every hop, so a stale sample
/// would fail the checksum.
fn pattern(i: usize, hop: usize) -> u8 {
    (i as u8).wrapping_mul(31).wrapping_add(hop as u8)
}

/// What the receiver reads: one byte per 4 KiB page and the last byte.
fn checksum(data: &[u8]) -> u64 {
    let mut sum: u64 = data.iter().step_by(4096).map(|&b| b as u64).sum();
    if let Some(&last) = data.last() {
        sum = sum.wrapping_mul(257) + last as u64;
    }
    sum
}

fn expected_checksum(bytes: usize, hop: usize) -> u64 {
    let mut sum: u64 = (0..bytes)
        .step_by(4096)
        .map(|i| pattern(i, hop) as u64)
        .sum();
    if bytes > 0 {
        sum = sum.wrapping_mul(257) + pattern(bytes - 1, hop) as u64;
    }
    sum
}

fn err(what: &str, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("{what}: {e:?}")
}

fn node(prefix: &str) -> Result<Node<Ipc>> {
    let config = config_for_prefix(prefix)?;
    NodeBuilder::new()
        .config(&config)
        .create::<Ipc>()
        .map_err(|e| err("creating the iceoryx2 node", e))
}

fn data_factory(
    node: &Node<Ipc>,
    bytes: usize,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], u64>> {
    let name = ServiceName::new(&data_service(bytes)).map_err(|e| err("service name", e))?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<u64>()
        .max_publishers(1)
        .max_subscribers(1)
        .subscriber_max_buffer_size(2)
        .history_size(0)
        .open_or_create()
        .map_err(|e| err(&format!("opening {}", data_service(bytes)), e))
}

fn ack_factory(
    node: &Node<Ipc>,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u64; 2], ()>> {
    let name = ServiceName::new(ACK_SERVICE).map_err(|e| err("service name", e))?;
    node.service_builder(&name)
        .publish_subscribe::<[u64; 2]>()
        .max_publishers(1)
        .max_subscribers(1)
        .subscriber_max_buffer_size(2)
        .history_size(0)
        .open_or_create()
        .map_err(|e| err("opening the ack service", e))
}

fn event(
    node: &Node<Ipc>,
    service: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>> {
    let name = ServiceName::new(service).map_err(|e| err("service name", e))?;
    node.service_builder(&name)
        .event()
        .open_or_create()
        .map_err(|e| err(&format!("opening the event service {service}"), e))
}

/// Kills the peer when the sender leaves early (an error), so no process is left behind.
struct PeerGuard(Option<Child>);

impl Drop for PeerGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

struct Row {
    bytes: usize,
    ours: [f64; 2],
    socket: [f64; 2],
}

fn hist() -> hdrhistogram::Histogram<u64> {
    // 1 ns to 100 s at 3 significant digits.
    hdrhistogram::Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds")
}

fn quantiles_us(h: &hdrhistogram::Histogram<u64>) -> [f64; 2] {
    [
        h.value_at_quantile(0.5) as f64 / 1e3,
        h.value_at_quantile(0.99) as f64 / 1e3,
    ]
}

impl Args {
    fn sizes(&self) -> Vec<usize> {
        if self.bytes.is_empty() {
            SIZES.to_vec()
        } else {
            self.bytes.clone()
        }
    }

    /// These arguments with only the payload sizes `bytes`.
    pub(super) fn with_bytes(&self, bytes: &[usize]) -> Self {
        Args {
            bytes: bytes.to_vec(),
            json: None,
            ..self.clone()
        }
    }

    pub(super) fn samples(&self) -> usize {
        self.samples
    }
}

/// One size's shared-memory and socket hops between two processes: `(p50, p99)` µs each.
pub(super) fn one_host(args: &Args) -> Result<Vec<([f64; 2], [f64; 2])>> {
    let pid = std::process::id();
    let prefix = format!("sgbenchipc_{pid}_");
    let socket_path = std::env::temp_dir().join(format!("sketchgrasp-bench-ipc-{pid}.sock"));
    let _ = std::fs::remove_file(&socket_path);
    let result = sender(args, &prefix, &socket_path);
    let _ = std::fs::remove_file(&socket_path);
    sketchgrasp_service_runtime::remove_run_leftovers(&prefix)?;
    Ok(result?.into_iter().map(|r| (r.ours, r.socket)).collect())
}

pub fn run(args: Args) -> Result<()> {
    if let Some(prefix) = &args.peer_prefix {
        let socket = args
            .peer_socket
            .as_ref()
            .context("--peer-prefix needs --peer-socket")?;
        return peer(prefix, socket, &args.sizes(), args.samples);
    }
    ensure!(args.samples > 0, "--samples must be at least 1");
    if args.across_hosts {
        return super::across_hosts::run(&args);
    }
    let pid = std::process::id();
    let prefix = format!("sgbenchipc_{pid}_");
    let socket_path = std::env::temp_dir().join(format!("sketchgrasp-bench-ipc-{pid}.sock"));
    let _ = std::fs::remove_file(&socket_path);
    let result = sender(&args, &prefix, &socket_path);
    let _ = std::fs::remove_file(&socket_path);
    // Every port is dropped and the peer has exited by now (or was killed).
    sketchgrasp_service_runtime::remove_run_leftovers(&prefix)?;
    let left = sketchgrasp_service_runtime::run_leftovers(&prefix);
    let rows = result?;
    ensure!(
        left.is_empty(),
        "the bench left shared-memory files behind: {left:?}"
    );

    println!(
        "{:>10} {:>14} {:>14} {:>14} {:>14}",
        "bytes", "iceoryx2 p50", "iceoryx2 p99", "socket p50", "socket p99"
    );
    for r in &rows {
        println!(
            "{:>10} {:>11.1} µs {:>11.1} µs {:>11.1} µs {:>11.1} µs",
            r.bytes, r.ours[0], r.ours[1], r.socket[0], r.socket[1]
        );
    }
    if let Some(path) = &args.json {
        let doc: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| {
                serde_json::json!({
                    "bytes": r.bytes,
                    "ours_p50_us": r.ours[0],
                    "ours_p99_us": r.ours[1],
                    "socket_p50_us": r.socket[0],
                    "socket_p99_us": r.socket[1],
                })
            })
            .collect();
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn sender(args: &Args, prefix: &str, socket_path: &std::path::Path) -> Result<Vec<Row>> {
    let node = node(prefix)?;
    let sizes = args.sizes();
    let mut outs: Vec<DataOut> = Vec::new();
    for &bytes in &sizes {
        let publisher = data_factory(&node, bytes)?
            .publisher_builder()
            .max_loaned_samples(1)
            .initial_max_slice_len(bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| err("creating a publisher", e))?;
        let notifier = event(&node, &data_service(bytes))?
            .notifier_builder()
            .create()
            .map_err(|e| err("creating a notifier", e))?;
        outs.push((publisher, notifier));
    }
    let ack_sub = ack_factory(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| err("creating the ack subscriber", e))?;
    let ack_listener = event(&node, ACK_SERVICE)?
        .listener_builder()
        .create()
        .map_err(|e| err("creating the ack listener", e))?;

    let listener = UnixListener::bind(socket_path)
        .with_context(|| format!("binding {}", socket_path.display()))?;
    listener.set_nonblocking(true)?;
    let exe = std::env::current_exe().context("locating this executable")?;
    let child = Command::new(exe)
        .args(["bench", "ipc", "--peer-prefix", prefix, "--peer-socket"])
        .arg(socket_path)
        .args(["--samples", &args.samples.to_string()])
        .arg("--bytes")
        .arg(
            sizes
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(","),
        )
        .stdin(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting the receiving peer")?;
    let mut guard = PeerGuard(Some(child));

    // Setup only (not measured): wait for the peer to connect, or to fail.
    let start = Instant::now();
    let mut stream = loop {
        match listener.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if let Some(c) = guard.0.as_mut() {
                    if let Some(status) = c.try_wait()? {
                        guard.0 = None;
                        bail!("the receiving peer exited before connecting ({status})");
                    }
                }
                if start.elapsed() > TIMEOUT {
                    bail!("the receiving peer did not connect within {TIMEOUT:?}");
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => return Err(e).context("accepting the peer's connection"),
        }
    };
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(TIMEOUT))?;
    let mut ready = [0u8; 1];
    stream
        .read_exact(&mut ready)
        .context("waiting for the peer's ready byte (see its messages above)")?;

    let wait_ack = |hop_desc: &str| -> Result<[u64; 2]> {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            if let Some(s) = ack_sub.receive().map_err(|e| err("receiving an ack", e))? {
                return Ok(*s.payload());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                bail!("no ack from the peer for {hop_desc} within {TIMEOUT:?}");
            }
            ack_listener
                .timed_wait(|_| {}, left)
                .map_err(|e| err("waiting for an ack", e))?;
        }
    };

    let mut rows = Vec::new();
    let mut buf = Vec::new();
    for (k, &bytes) in sizes.iter().enumerate() {
        eprintln!("{bytes} B: {} hops each way", args.samples);
        let (publisher, notifier) = &outs[k];
        let mut ours = hist();
        for hop in 0..WARMUP + args.samples {
            let sample = publisher
                .loan_slice_uninit(bytes)
                .map_err(|e| err("loaning a sample", e))?;
            let mut sample = sample.write_from_fn(|i| pattern(i, hop));
            *sample.user_header_mut() = now_ns();
            sample.send().map_err(|e| err("sending", e))?;
            notifier
                .notify()
                .map_err(|e| err("notifying the peer", e))?;
            let [ns, sum] = wait_ack(&format!("{bytes} B over iceoryx2"))?;
            ensure!(
                sum == expected_checksum(bytes, hop),
                "the peer read wrong bytes over iceoryx2 ({bytes} B, hop {hop})"
            );
            if hop >= WARMUP {
                ours.saturating_record(ns.max(1));
            }
        }
        let mut socket = hist();
        buf.resize(bytes, 0);
        for hop in 0..WARMUP + args.samples {
            for (i, b) in buf.iter_mut().enumerate() {
                *b = pattern(i, hop);
            }
            let mut head = [0u8; 16];
            head[..8].copy_from_slice(&(bytes as u64).to_le_bytes());
            head[8..].copy_from_slice(&now_ns().to_le_bytes());
            stream.write_all(&head)?;
            stream
                .write_all(&buf)
                .with_context(|| format!("writing {bytes} B to the socket"))?;
            let mut ack = [0u8; 16];
            stream
                .read_exact(&mut ack)
                .with_context(|| format!("reading the socket ack for {bytes} B"))?;
            let ns = u64::from_le_bytes(ack[..8].try_into().expect("8 bytes"));
            let sum = u64::from_le_bytes(ack[8..].try_into().expect("8 bytes"));
            ensure!(
                sum == expected_checksum(bytes, hop),
                "the peer read wrong bytes over the socket ({bytes} B, hop {hop})"
            );
            if hop >= WARMUP {
                socket.saturating_record(ns.max(1));
            }
        }
        rows.push(Row {
            bytes,
            ours: quantiles_us(&ours),
            socket: quantiles_us(&socket),
        });
    }
    // A zero length tells the peer to stop.
    stream.write_all(&[0u8; 16])?;
    let mut child = guard.0.take().expect("peer still owned");
    let status = child.wait()?;
    ensure!(status.success(), "the receiving peer failed ({status})");
    drop((outs, ack_sub, ack_listener, node));
    Ok(rows)
}

/// The receiving side, in the spawned process.
fn peer(
    prefix: &str,
    socket_path: &std::path::Path,
    sizes: &[usize],
    samples: usize,
) -> Result<()> {
    let mut stream = UnixStream::connect(socket_path)
        .with_context(|| format!("connecting to {}", socket_path.display()))?;
    stream.set_read_timeout(Some(TIMEOUT))?;
    let node = node(prefix)?;
    let mut ins: Vec<DataIn> = Vec::new();
    for &bytes in sizes {
        let sub = data_factory(&node, bytes)?
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .map_err(|e| err("creating a subscriber", e))?;
        let listener = event(&node, &data_service(bytes))?
            .listener_builder()
            .create()
            .map_err(|e| err("creating a listener", e))?;
        ins.push((sub, listener));
    }
    let ack_pub = ack_factory(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| err("creating the ack publisher", e))?;
    let ack_notifier = event(&node, ACK_SERVICE)?
        .notifier_builder()
        .create()
        .map_err(|e| err("creating the ack notifier", e))?;
    stream.write_all(b"R")?;

    let mut buf = Vec::new();
    for (sub, listener) in &ins {
        let waitset = WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(|e| err("creating the WaitSet", e))?;
        let _guard = waitset
            .attach_notification(listener)
            .map_err(|e| err("attaching to the WaitSet", e))?;
        let mut done = 0;
        let mut last = Instant::now();
        while done < WARMUP + samples {
            let mut failure = None;
            let before = done;
            waitset
                .wait_and_process_once_with_timeout(
                    |_| {
                        let _ = listener.try_wait(|_| {});
                        loop {
                            match sub.receive() {
                                Ok(Some(s)) => {
                                    let ns = now_ns().saturating_sub(*s.user_header());
                                    let sum = checksum(s.payload());
                                    drop(s);
                                    let sent = match ack_pub.loan_uninit() {
                                        Ok(a) => a
                                            .write_payload([ns, sum])
                                            .send()
                                            .map_err(|e| err("sending an ack", e)),
                                        Err(e) => Err(err("loaning an ack", e)),
                                    };
                                    if let Err(e) = sent {
                                        failure = Some(e);
                                        break;
                                    }
                                    if let Err(e) = ack_notifier.notify() {
                                        failure = Some(err("notifying the sender", e));
                                        break;
                                    }
                                    done += 1;
                                }
                                Ok(None) => break,
                                Err(e) => {
                                    failure = Some(err("receiving", e));
                                    break;
                                }
                            }
                        }
                        CallbackProgression::Continue
                    },
                    TIMEOUT,
                )
                .map_err(|e| err("waiting in the WaitSet", e))?;
            if let Some(e) = failure {
                return Err(e);
            }
            if done > before {
                last = Instant::now();
            } else if last.elapsed() > TIMEOUT {
                bail!("no sample from the sender within {TIMEOUT:?}");
            }
        }
        // The same size over the socket, then the next size.
        for _ in 0..WARMUP + samples {
            socket_hop(&mut stream, &mut buf)?;
        }
    }
    let mut head = [0u8; 16];
    stream
        .read_exact(&mut head)
        .context("reading the stop message from the socket")?;
    ensure!(head == [0u8; 16], "unexpected message instead of stop");
    drop((ins, ack_pub, ack_notifier, node));
    Ok(())
}

/// One socket hop on the receiving side: the full payload is copied out of the socket before the
/// stamp.
fn socket_hop(stream: &mut UnixStream, buf: &mut Vec<u8>) -> Result<()> {
    let mut head = [0u8; 16];
    stream
        .read_exact(&mut head)
        .context("reading from the socket")?;
    let bytes = u64::from_le_bytes(head[..8].try_into().expect("8 bytes")) as usize;
    let sent = u64::from_le_bytes(head[8..].try_into().expect("8 bytes"));
    buf.resize(bytes, 0);
    stream
        .read_exact(buf)
        .context("reading a payload from the socket")?;
    let ns = now_ns().saturating_sub(sent);
    let sum = checksum(buf);
    let mut ack = [0u8; 16];
    ack[..8].copy_from_slice(&ns.to_le_bytes());
    ack[8..].copy_from_slice(&sum.to_le_bytes());
    stream.write_all(&ack)?;
    Ok(())
}
