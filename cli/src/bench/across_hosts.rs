//! `sketchgrasp bench ipc --across-hosts`: an Fc-sized message from a publisher on host a to a
//! subscriber on host b, against the same size in shared memory on one host, in one run.
//!
//! The two hosts are network namespaces joined by a veth pair. Each runs its bridge as the
//! two-host graph does (`demo --service bridge`: the link tunnel, Zenoh over TCP). This process publishes
//! `image/features` on host a's prefix, stamping CLOCK_MONOTONIC into the payload's first eight
//! bytes right before `send()`, and takes the sample on host b's prefix: the one-way time,
//! publisher to subscriber, through both bridges and the link. Both namespaces share this
//! machine's clock, so one clock times both ends (the bridge's offset estimate is not used). One
//! message is in flight at a time; every payload is checked. The shared-memory row is
//! `bench ipc`'s iceoryx2 hop between two processes at the same size.

use std::io::BufRead;
use std::process::{Child, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{bail, ensure, Context, Result};
use sketchgrasp_ipc_types::{names, Header};
use sketchgrasp_launch::netns::{is_root, Side, TwoHosts};
use sketchgrasp_service_runtime::{now_ns, Flow, Runtime, Wake};

/// Fc at the paper's 640×480: 40 × 30 cells × 128 channels, two views, f32.
pub const FC_FLOATS: usize = 40 * 30 * 128 * 2;
const WARMUP: usize = 10;
const TIMEOUT: Duration = Duration::from_secs(20);

struct Bridge(Option<Child>);

impl Drop for Bridge {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            crate::two_hosts::interrupt(&mut c, Duration::from_secs(10));
        }
    }
}

fn start_bridge(
    hosts: &TwoHosts,
    side: Side,
    prefix: &str,
    token: &std::path::Path,
    ready: mpsc::Sender<String>,
) -> Result<Bridge> {
    let exe = std::env::current_exe().context("locating this executable")?;
    let endpoint = format!("tcp/{}:7447", hosts.addr_a);
    let (host, peer, link, topic) = match side {
        Side::A => (
            "a",
            "b",
            ["--listen", &endpoint],
            ["--out".to_string(), names::IMAGE_FEATURES.to_string()],
        ),
        Side::B => (
            "b",
            "a",
            ["--connect", &endpoint],
            ["--in".to_string(), format!("{}@a", names::IMAGE_FEATURES)],
        ),
    };
    let mut child = hosts
        .command(side, exe)
        .args(["demo", "--service", "bridge", "--", "--prefix", prefix])
        .args(["--graph", "bench-ipc", "--host", host, "--peer", peer])
        .arg("--token-file")
        .arg(token)
        .args(link)
        .args(topic)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting host {host}'s bridge"))?;
    let stderr = child.stderr.take().expect("piped");
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.contains("bridge ready") {
                let _ = ready.send(line.clone());
            }
            if line.contains("error") || line.contains("dropped") {
                eprintln!("[host {host}] {line}");
            }
        }
    });
    Ok(Bridge(Some(child)))
}

fn pattern(i: usize, hop: usize) -> f32 {
    ((i * 31 + hop) % 1021) as f32
}

/// The cross-host hop's (p50, p99) in µs.
fn across(hosts: &TwoHosts, samples: usize) -> Result<([f64; 2], String)> {
    let pid = std::process::id();
    let (prefix_a, prefix_b) = (format!("sgbenchxa_{pid}_"), format!("sgbenchxb_{pid}_"));
    let rt_a = Runtime::new(&prefix_a, "bench-pub")?;
    let rt_b = Runtime::new(&prefix_b, "bench-sub")?;
    let out = rt_a.slice_output::<f32>(names::IMAGE_FEATURES, FC_FLOATS)?;
    let input = rt_b.slice_input::<f32>(names::IMAGE_FEATURES)?;
    let (tx, ready) = mpsc::channel();
    let token = std::env::temp_dir().join(format!("sketchgrasp-bench-link-{pid}.token"));
    let _ = std::fs::remove_file(&token);
    crate::two_hosts::write_token(&token)?;
    let started = start_bridge(hosts, Side::A, &prefix_a, &token, tx.clone())
        .and_then(|a| start_bridge(hosts, Side::B, &prefix_b, &token, tx).map(|b| (a, b)));
    let _bridges = started.inspect_err(|_| {
        let _ = std::fs::remove_file(&token);
    })?;
    // Host b's line names host a and the offset it measured.
    let mut offsets = String::new();
    for _ in 0..2 {
        let line = ready.recv_timeout(TIMEOUT).map_err(|_| {
            anyhow::anyhow!("the bridges did not find each other within {TIMEOUT:?}")
        })?;
        if offsets.is_empty() || line.contains("host a answers") {
            offsets = line;
        }
    }
    // Both bridges have read it.
    let _ = std::fs::remove_file(&token);
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 100_000_000_000, 3)?;
    for hop in 0..WARMUP + samples {
        let sample = out
            .publisher
            .loan_slice_uninit(FC_FLOATS)
            .map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
        let mut sample = sample.write_from_fn(|i| pattern(i, hop));
        *sample.user_header_mut() = Header {
            seq: hop as u64,
            ..Header::default()
        };
        let t0 = now_ns();
        let [lo, hi] = [t0 as u32, (t0 >> 32) as u32].map(f32::from_bits);
        sample.payload_mut()[0] = lo;
        sample.payload_mut()[1] = hi;
        sample.send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
        out.notify()?;
        let mut got: Option<u64> = None;
        let mut failure = None;
        rt_b.run(&[input.wait_with_deadline(TIMEOUT)], None, |w| {
            match w {
                Wake::Input(_) => {
                    while let Ok(Some(s)) = input.subscriber.receive() {
                        let t1 = now_ns();
                        let p = s.payload();
                        if s.user_header().seq != hop as u64 || p.len() != FC_FLOATS {
                            continue;
                        }
                        let t0 = u64::from(p[0].to_bits()) | (u64::from(p[1].to_bits()) << 32);
                        if (2..p.len()).step_by(997).any(|i| p[i] != pattern(i, hop)) {
                            failure = Some(format!("hop {hop}: the payload arrived changed"));
                        }
                        got = Some(t1.saturating_sub(t0));
                    }
                }
                Wake::Deadline(_) => {
                    failure = Some(format!(
                        "hop {hop}: nothing arrived on host b in {TIMEOUT:?}"
                    ));
                    return Flow::Stop;
                }
                _ => {}
            }
            if got.is_some() {
                Flow::Stop
            } else {
                Flow::Continue
            }
        })?;
        if let Some(f) = failure {
            bail!(f);
        }
        let ns = got.context("interrupted")?;
        if hop >= WARMUP {
            hist.saturating_record(ns.max(1));
        }
    }
    drop((out, input, rt_a, rt_b));
    for p in [&prefix_a, &prefix_b] {
        sketchgrasp_service_runtime::remove_run_leftovers(p)?;
    }
    let q = |x: f64| hist.value_at_quantile(x) as f64 / 1e3;
    Ok(([q(0.5), q(0.99)], offsets))
}

pub fn run(args: &super::ipc::Args) -> Result<()> {
    ensure!(
        is_root(),
        "--across-hosts makes two network namespaces and a veth pair (ip netns): run it as root"
    );
    let bytes = FC_FLOATS * 4;
    let samples = args.samples();
    eprintln!(
        "{bytes} B (Fc at 640×480, two views): {samples} hops in shared memory, then across hosts"
    );
    let local = super::ipc::one_host(&args.with_bytes(&[bytes]))?;
    let (shm, socket) = local[0];
    let hosts = TwoHosts::create(&format!("x{}", std::process::id() % 100_000))?;
    let (cross, offsets) = across(&hosts, samples)?;
    drop(hosts);
    println!("{bytes} B, {samples} hops each, p50 / p99:");
    println!(
        "  iceoryx2, one host (two processes)   {:>9.1} / {:>9.1} µs",
        shm[0], shm[1]
    );
    println!(
        "  Unix socket, one host                {:>9.1} / {:>9.1} µs",
        socket[0], socket[1]
    );
    println!(
        "  across hosts (tunnel, Zenoh, veth)   {:>9.1} / {:>9.1} µs",
        cross[0], cross[1]
    );
    println!(
        "  across hosts / iceoryx2 p50: {:.1}×   ({})",
        cross[0] / shm[0].max(1e-3),
        offsets.trim_start_matches("[bridge] ")
    );
    Ok(())
}
