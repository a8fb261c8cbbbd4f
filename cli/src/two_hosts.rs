//! `sketchgrasp demo --two-hosts`: the demo graph split across two hosts on this machine. Two
//! network namespaces joined by a veth pair stand for the two computers: host a runs the camera
//! and the image encoder, host b the sketch source, sketch encoder, detector and executor; each
//! has its own iceoryx2 prefix and launcher (`sketchgrasp launch FILE --host a|b`), and the
//! topics that cross go through each host's bridge and the link tunnel (Zenoh on TCP). This
//! process watches host b's outcomes, as the one-host demo does, and removes everything it made
//! on exit, also on Ctrl-C.

use std::collections::BTreeSet;
use std::io::BufRead;
use std::process::{Child, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use sketchgrasp_ipc_types::{names, GraspOutcome};
use sketchgrasp_launch::hosts::{place_nodes, two_host_tables};
use sketchgrasp_launch::netns::{is_root, Side, TwoHosts};
use sketchgrasp_service_runtime::{remove_run_leftovers, run_leftovers, Exit, Runtime};

use crate::demo::{collect_outcomes, graph_toml, Args, FrameResult, Launch};

/// The port host a's bridge listens on, on its end of the link.
const PORT: u16 = 7447;

/// Which host runs each node of the demo graph.
fn host_of(node: &str) -> &'static str {
    match node {
        "camera" | "image-encoder" => "a",
        _ => "b",
    }
}

/// A host's launcher; SIGINT, then SIGKILL after the grace, when dropped.
struct HostLauncher {
    host: &'static str,
    child: Option<Child>,
    /// Its bridge's `bridge ready: …` line (the peer and the clock offset), once printed.
    ready: Arc<Mutex<Option<String>>>,
}

impl HostLauncher {
    fn start(
        hosts: &TwoHosts,
        side: Side,
        exe: &std::path::Path,
        file: &std::path::Path,
    ) -> anyhow::Result<Self> {
        let host = match side {
            Side::A => "a",
            Side::B => "b",
        };
        let mut child = hosts
            .command(side, exe)
            .arg("launch")
            .arg(file)
            .args(["--host", host])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting host {host}'s launcher"))?;
        // The bridges' lines (the link, the clock offset) and any error are shown; the nodes'
        // chatter is not, as in the one-host demo.
        let stderr = child.stderr.take().expect("piped");
        let ready = Arc::new(Mutex::new(None));
        let seen = ready.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                if line.contains("[bridge]") || line.contains("error") || line.contains("gave up") {
                    eprintln!("[host {host}] {line}");
                }
                if let Some(rest) = line.split("bridge ready: ").nth(1) {
                    if let Ok(mut r) = seen.lock() {
                        r.get_or_insert_with(|| rest.to_string());
                    }
                }
            }
        });
        Ok(HostLauncher {
            host,
            child: Some(child),
            ready,
        })
    }

    /// SIGINT, as Ctrl-C would; SIGKILL after `grace`. Whether it exited cleanly.
    fn stop(&mut self, grace: Duration) -> bool {
        let Some(mut child) = self.child.take() else {
            return true;
        };
        let clean = interrupt(&mut child, grace);
        if !clean {
            eprintln!(
                "[demo] host {}'s launcher did not stop cleanly in {grace:?}",
                self.host
            );
        }
        clean
    }
}

/// SIGINT to `child`, as Ctrl-C would, then SIGKILL if it has not exited after `grace`.
/// Whether it exited by itself, successfully.
pub fn interrupt(child: &mut Child, grace: Duration) -> bool {
    // SAFETY: kill(2) on our own child, not yet waited for.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let deadline = Instant::now() + grace;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return status.success(),
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return false;
            }
        }
    }
}

impl Drop for HostLauncher {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(20));
    }
}

/// A random token (32 hex digits from the OS) in a new 0600 file.
pub fn write_token(path: &std::path::Path) -> anyhow::Result<()> {
    use std::io::{Read, Write};
    use std::os::unix::fs::OpenOptionsExt;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom for the link's token")?;
    let token: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("writing {}", path.display()))?;
    writeln!(f, "{token}")?;
    Ok(())
}

/// Runs the demo split across two hosts: the frames' results on host b, and what host b's
/// bridge said of host a once it answered (the clock offset and its uncertainty).
pub fn run_graph(args: &Args) -> anyhow::Result<(Vec<FrameResult>, String)> {
    if args.replay.is_some() || args.record.is_some() || args.trace.wanted() {
        bail!("--two-hosts runs the live demo: without --replay, --record or --trace");
    }
    if args.source.source != sketchgrasp_camera::Source::Synthetic {
        bail!("--two-hosts runs the synthetic camera");
    }
    if !is_root() {
        bail!("--two-hosts makes two network namespaces and a veth pair (ip netns): run it as root, e.g. with sudo");
    }
    crate::model_dir::require_weights(&args.weights)?;
    for c in &args.categories {
        sketchgrasp_world::Category::from_name(c).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let mut args = args.clone();
    crate::model_dir::make_absolute(&mut args.weights)?;
    let exe = std::env::current_exe().context("locating this executable")?;
    let pid = std::process::id();
    let prefix = |host: &str| format!("sgdemo2{host}_{pid}_");
    // Subscribed (and Ctrl-C handled) before anything exists.
    let rt = Runtime::new(&prefix("b"), "demo")?;
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME)?;
    let dir = std::env::temp_dir().join(format!("sketchgrasp-demo2-{pid}"));
    std::fs::create_dir_all(&dir)?;
    let hosts = TwoHosts::create(&(pid % 100_000).to_string())?;
    eprintln!(
        "[demo] host a: network namespace {} ({} on {}), host b: {} ({} on {})",
        hosts.ns_a, hosts.addr_a, hosts.veth_a, hosts.ns_b, hosts.addr_b, hosts.veth_b
    );
    let exe_str = exe.display().to_string();
    // A fresh token for this run's link, only for this run's two hosts.
    let token_file = dir.join("link.token");
    write_token(&token_file)?;
    let token_str = token_file.display().to_string();
    let mut files = Vec::new();
    for host in ["a", "b"] {
        let graph = graph_toml(&args, Some(&prefix(host)), &Launch::MultiCall(exe.clone()));
        let text = place_nodes(&graph, host_of)
            + &two_host_tables(
                &exe_str,
                &["demo", "--service", "bridge", "--"],
                &token_str,
                &hosts.addr_a,
                PORT,
            );
        let file = dir.join(format!("host-{host}.toml"));
        std::fs::write(&file, text)?;
        files.push(file);
    }
    let expected: BTreeSet<u64> = (0..args.frame_count()).collect();
    let result = (|| -> anyhow::Result<_> {
        let mut a = HostLauncher::start(&hosts, Side::A, &exe, &files[0])?;
        let mut b = HostLauncher::start(&hosts, Side::B, &exe, &files[1])?;
        let (results, failure, exit) = collect_outcomes(&rt, &outcomes, &expected, args.timeout_s);
        let clean = b.stop(Duration::from_secs(20)) & a.stop(Duration::from_secs(20));
        let offset = b
            .ready
            .lock()
            .ok()
            .and_then(|r| r.clone())
            .unwrap_or_default();
        Ok((results, failure, exit, clean, offset))
    })();
    drop(outcomes);
    drop(rt);
    drop(hosts);
    let _ = std::fs::remove_dir_all(&dir);
    let mut left = Vec::new();
    for host in ["a", "b"] {
        remove_run_leftovers(&prefix(host))?;
        left.extend(run_leftovers(&prefix(host)));
    }
    let (results, failure, exit, clean, offset) = result?;
    if !left.is_empty() {
        bail!("the run left shared-memory files behind: {left:?}");
    }
    if exit? == Exit::Signal {
        bail!("interrupted; the namespaces and the hosts' processes are gone");
    }
    if let Some(f) = failure {
        bail!(f);
    }
    if !clean {
        bail!("a host's launcher did not stop cleanly");
    }
    Ok((results.into_values().collect(), offset))
}
