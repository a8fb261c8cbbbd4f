//! The pipeline split across two hosts: two network namespaces joined by a veth pair, camera and
//! image encoder launched in one (`launch FILE --host a`), the sketch source, sketch encoder,
//! detector and executor in the other (`--host b`), each host with its own iceoryx2 prefix, the
//! topics that cross (camera/frame, image/features one way, sketch/query the other) through each
//! host's bridge and the link tunnel (Zenoh on TCP). Needs root (`ip netns`); CI runs as root,
//! elsewhere the tests say they were skipped.
//!
//! The outcomes of the split run equal the one-host run's, frame by frame (same seed, lock-step).
//! With the link cut for 2 s mid-run, host b's bridge logs the loss and the return, and outcomes
//! flow again within 1 s of the link being back.

use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use sketchgrasp_e2e::{
    pipeline_graph_with, split_across_hosts, write_token, Launched, Net, Scratch,
};
use sketchgrasp_ipc_types::{names, GraspOutcome, Header, Stage};
use sketchgrasp_launch::netns::{is_root, Side, TwoHosts};
use sketchgrasp_profile::latency::{end_to_end_ns, hop_gaps};
use sketchgrasp_service_runtime::{Flow, Input, Runtime, Wake};

const NODE: &str = env!("CARGO_BIN_EXE_sketchgrasp-e2e-node");
const WATCHDOG: Duration = Duration::from_secs(120);
const FRAMES: u64 = 8;
/// The fault tests' frame budget: none (`--frames 0`), so frames keep coming after the fault
/// however many its timeouts used up.
const UNLIMITED: u64 = 0;
/// How far host a's CLOCK_MONOTONIC is set ahead of host b's.
const CLOCK_AHEAD_S: u32 = 1000;

/// What a frame's outcome says, without its timing.
type Outcome = (u32, u32, [u32; 5], String);

fn key(o: &GraspOutcome) -> Outcome {
    let g = o.grasp;
    (
        o.status,
        o.has_grasp,
        [g.x, g.y, g.w, g.h, g.theta_deg].map(f32::to_bits),
        o.grasped_category.as_str().to_string(),
    )
}

fn source_args(frames: u64, frame_timeout_ms: u64) -> Vec<String> {
    [
        "--sketch",
        "builtin:banana",
        "--sketch",
        "builtin:cup",
        "--every",
        "4",
        "--lockstep",
        "--frames",
        &frames.to_string(),
        "--frame-timeout-ms",
        &frame_timeout_ms.to_string(),
    ]
    .map(String::from)
    .to_vec()
}

fn graph(prefix: &str, frames: u64, frame_timeout_ms: u64) -> String {
    pipeline_graph_with(
        &Net::tiny(),
        NODE,
        prefix,
        &source_args(frames, frame_timeout_ms),
        true,
        false,
    )
}

/// Each frame's outcome, its header and when the test saw it.
type Seen = BTreeMap<u64, (Instant, Outcome, Header)>;

/// Outcomes by frame as they arrive on `prefix`, until `done`.
fn collect(
    rt: &Runtime,
    outcomes: &Input<GraspOutcome>,
    mut on_tick: impl FnMut(&Seen),
    done: impl Fn(&Seen) -> bool,
) -> Seen {
    let mut seen = BTreeMap::new();
    let deadline = Instant::now() + WATCHDOG;
    while !done(&seen) {
        assert!(
            Instant::now() < deadline,
            "watchdog: outcomes so far {seen:?}"
        );
        rt.run(
            &[outcomes.wait_with_deadline(Duration::from_millis(20))],
            None,
            |w| {
                if let Wake::Input(_) = w {
                    while let Ok(Some(s)) = outcomes.subscriber.receive() {
                        seen.entry(s.user_header().seq).or_insert((
                            Instant::now(),
                            key(s.payload()),
                            *s.user_header(),
                        ));
                    }
                }
                Flow::Stop
            },
        )
        .unwrap();
        on_tick(&seen);
    }
    seen
}

fn one_host(dir: &Path, tag: &str) -> BTreeMap<u64, Outcome> {
    let prefix = format!("sg2h_{tag}1_{}_", std::process::id());
    let rt = Runtime::new(&prefix, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let file = dir.join("one.toml");
    std::fs::write(&file, graph(&prefix, FRAMES, 5000)).unwrap();
    let mut launched = Launched::start(NODE, &file);
    let seen = collect(&rt, &outcomes, |_| {}, |s| s.len() as u64 >= FRAMES);
    launched.interrupt(Duration::from_secs(30));
    seen.into_iter().map(|(k, (_, o, _))| (k, o)).collect()
}

/// Host a's and host b's launchers, each in its namespace with its own prefix.
struct Split {
    hosts: TwoHosts,
    a: Launched,
    b: Launched,
    prefix_b: String,
}

const TOKEN: &str = "e2e-link-token-0123456789";

fn split(dir: &Path, tag: &str, frames: u64, frame_timeout_ms: u64) -> Split {
    split_with_tokens(dir, tag, frames, frame_timeout_ms, [TOKEN, TOKEN])
}

/// [`split`] with each host's own copy of the link token.
fn split_with_tokens(
    dir: &Path,
    tag: &str,
    frames: u64,
    frame_timeout_ms: u64,
    tokens: [&str; 2],
) -> Split {
    let hosts = TwoHosts::create(&format!("{tag}{}", std::process::id() % 10_000)).unwrap();
    let start = |side: Side, host: &str| {
        let prefix = format!("sg2h_{tag}{host}_{}_", std::process::id());
        let token = dir.join(format!("{host}.token"));
        write_token(&token, tokens[(host == "b") as usize]);
        let text = split_across_hosts(
            &graph(&prefix, frames, frame_timeout_ms),
            NODE,
            &hosts.addr_a,
            &token,
        );
        let file = dir.join(format!("{host}.toml"));
        std::fs::write(&file, text).unwrap();
        // Host a's clock runs CLOCK_AHEAD_S ahead, as another machine's would.
        let mut command = match side {
            Side::A => hosts.command_with_clock(side, NODE, CLOCK_AHEAD_S),
            Side::B => hosts.command(side, NODE),
        };
        command.arg("launch").arg(&file).args(["--host", host]);
        let spawn = move || match side {
            Side::A => Launched::spawn_group(command),
            Side::B => Launched::spawn(command),
        };
        (spawn, prefix)
    };
    let (a, _) = start(Side::A, "a");
    let (b, prefix_b) = start(Side::B, "b");
    let (a, b) = (a(), b());
    Split {
        hosts,
        a,
        b,
        prefix_b,
    }
}

fn skipped() -> bool {
    if !is_root() {
        eprintln!("skipped: two hosts need network namespaces (ip netns): run as root");
        return true;
    }
    false
}

#[test]
fn split_across_two_hosts_the_outcomes_equal_the_one_host_run() {
    if skipped() {
        return;
    }
    let dir = Scratch::new("sg2h-eq");
    let expected = one_host(&dir.0, "eq");
    let mut s = split(&dir.0, "eq", FRAMES, 5000);
    let rt = Runtime::new(&s.prefix_b, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let seen = collect(&rt, &outcomes, |_| {}, |s| s.len() as u64 >= FRAMES);
    let got: BTreeMap<u64, Outcome> = seen.iter().map(|(k, (_, o, _))| (*k, o.clone())).collect();
    s.b.interrupt(Duration::from_secs(30));
    s.a.interrupt(Duration::from_secs(30));
    let hits = |m: &BTreeMap<u64, Outcome>| {
        m.values()
            .filter(|o| o.0 == sketchgrasp_ipc_types::outcome_status::HIT)
            .count()
    };
    assert_eq!(got, expected);
    assert_eq!(hits(&got), hits(&expected));
    // Host a's stamps arrive moved onto host b's clock: every stage and hop of every frame is
    // short and in order, where the raw stamps would be 1000 s apart.
    for (seq, (_, _, h)) in &seen {
        let e2e = end_to_end_ns(h).unwrap_or(u64::MAX);
        assert!(e2e < 60_000_000_000, "frame {seq}: end to end {e2e} ns");
        for (hop, gap) in hop_gaps(h) {
            assert!(gap < 10_000_000_000, "frame {seq}: hop {hop} {gap} ns");
        }
        let ie = h.stamp(Stage::ImageEncoder);
        let det = h.stamp(Stage::GraspDetector);
        assert!(ie.published_ns <= det.received_ns, "frame {seq}: {h:?}");
    }
    // The bridge on b found host a and measured the clocks' offset.
    assert!(
        s.b.log
            .iter()
            .any(|l| l.contains("bridge ready: host a answers, clock offset")),
        "{:#?}",
        s.b.log
    );
    drop(s.hosts);
}

#[test]
fn the_link_cut_for_two_seconds_frames_flow_again_within_a_second() {
    if skipped() {
        return;
    }
    let dir = Scratch::new("sg2h-cut");
    // A frame lost with the link is re-triggered after 500 ms.
    let mut s = split(&dir.0, "cut", UNLIMITED, 500);
    let rt = Runtime::new(&s.prefix_b, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let restored: Cell<Option<Instant>> = Cell::new(None);
    let cut: Cell<Option<Instant>> = Cell::new(None);
    let seen = collect(
        &rt,
        &outcomes,
        |seen| {
            if cut.get().is_none() && seen.len() >= 3 {
                s.hosts.set_link(false).unwrap();
                cut.set(Some(Instant::now()));
            }
            if let (Some(c), None) = (cut.get(), restored.get()) {
                if c.elapsed() >= Duration::from_secs(2) {
                    s.hosts.set_link(true).unwrap();
                    restored.set(Some(Instant::now()));
                }
            }
        },
        |seen| {
            restored
                .get()
                .is_some_and(|r| seen.values().filter(|(t, _, _)| *t > r).count() >= 2)
        },
    );
    let (cut, restored) = (cut.get().unwrap(), restored.get().unwrap());
    let during = seen
        .values()
        .filter(|(t, _, _)| *t > cut + Duration::from_millis(100) && *t < restored)
        .count();
    let first_after = seen
        .values()
        .map(|(t, _, _)| *t)
        .filter(|t| *t > restored)
        .min()
        .unwrap();
    // Host b's bridge logs the return at its next health check.
    s.b.wait_line(WATCHDOG, |l| l.contains("host a: answering again after"));
    s.b.interrupt(Duration::from_secs(30));
    s.a.interrupt(Duration::from_secs(30));
    let back = first_after - restored;
    eprintln!(
        "link cut 2 s: {during} outcome(s) while cut, first outcome {back:?} after it was back"
    );
    assert_eq!(during, 0, "nothing can cross a cut link");
    assert!(
        back <= Duration::from_secs(1),
        "first outcome {back:?} after the link was back"
    );
    let log = s.b.log.join("\n");
    assert!(log.contains("host a: no answer for"), "{log}");
    assert!(log.contains("host a: answering again after"), "{log}");
    // Host b's stages kept running through the cut: no restart.
    assert!(!log.contains("restarting"), "{log}");
}

#[test]
fn host_a_killed_host_b_keeps_its_state_and_frames_flow_again_within_a_second() {
    if skipped() {
        return;
    }
    let dir = Scratch::new("sg2h-kill");
    let mut s = split(&dir.0, "kill", UNLIMITED, 500);
    let rt = Runtime::new(&s.prefix_b, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    // Every process of host a (camera, image encoder, bridge), from its launcher's lines.
    let mut pids = BTreeMap::new();
    while pids.len() < 3 {
        let line = s.a.wait_line(WATCHDOG, |l| l.contains(": started, pid "));
        let node = line
            .trim_start_matches("[launch] ")
            .split(':')
            .next()
            .unwrap()
            .to_string();
        pids.insert(node, Launched::parse_started_pid(&line).unwrap());
    }
    let killed: Cell<Option<Instant>> = Cell::new(None);
    // When host a's launcher said its restarted bridge was ready (host b answered it again).
    let back: Cell<Option<Instant>> = Cell::new(None);
    let a = &mut s.a;
    let seen = collect(
        &rt,
        &outcomes,
        |seen| {
            if killed.get().is_none() && seen.len() >= 3 {
                for pid in pids.values() {
                    // SAFETY: kill(2) of host a's processes, which this test's launcher started.
                    unsafe { libc::kill(*pid as i32, libc::SIGKILL) };
                }
                killed.set(Some(Instant::now()));
            }
            while let Ok(line) = a.lines.try_recv() {
                if killed.get().is_some() && back.get().is_none() && line.contains("bridge: ready")
                {
                    back.set(Some(Instant::now()));
                }
                a.log.push(line);
            }
        },
        // Frames triggered while host a is down are lost; the source moves on after 500 ms.
        |seen| back.get().is_some() && seen.keys().any(|&k| k >= FRAMES - 1),
    );
    let (killed, back) = (killed.get().unwrap(), back.get().unwrap());
    s.b.wait_line(WATCHDOG, |l| l.contains("host a: its bridge restarted"));
    s.b.interrupt(Duration::from_secs(30));
    s.a.interrupt(Duration::from_secs(30));
    let first_after = |t0: Instant| {
        seen.values()
            .map(|(t, _, _)| *t)
            .filter(|t| *t > t0)
            .min()
            .unwrap()
    };
    // Frames may flow before the launcher prints the bridge's ready line: then that is 0.
    let gap = first_after(killed) - killed;
    let recovery = first_after(killed).saturating_duration_since(back);
    eprintln!(
        "host a killed: ready again {:?} later; the next outcome on host b {gap:?} after the kill, {recovery:?} after host a was ready; frames {:?}",
        back - killed,
        seen.keys()
    );
    assert!(recovery <= Duration::from_secs(1), "{recovery:?}");
    let a_log = s.a.log.join("\n");
    for node in pids.keys() {
        let line = format!("{node}: killed by signal 9 (SIGKILL); restarting");
        assert!(a_log.contains(&line), "{a_log}");
    }
    // Host b's bridge saw it; its stages never restarted: their state (the query, Fs) was kept.
    let b_log = s.b.log.join("\n");
    assert!(b_log.contains("host a: its bridge restarted"), "{b_log}");
    assert!(!b_log.contains("restarting"), "{b_log}");
}

#[test]
fn a_host_without_the_links_token_is_refused() {
    if skipped() {
        return;
    }
    let dir = Scratch::new("sg2h-tok");
    let mut s = split_with_tokens(
        &dir.0,
        "tok",
        FRAMES,
        500,
        [TOKEN, "someone-elses-token-987654"],
    );
    // Host a's bridge answers nobody, host b's is never let in: neither becomes ready, and no
    // query reaches host a's camera.
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        s.a.drain();
        s.b.drain();
    }
    s.b.interrupt(Duration::from_secs(30));
    s.a.interrupt(Duration::from_secs(30));
    let (a, b) = (s.a.log.join("\n"), s.b.log.join("\n"));
    assert!(b.contains("bridge: started"), "{b}");
    assert!(
        !a.contains("bridge ready") && !b.contains("bridge ready"),
        "{a}\n{b}"
    );
    assert!(!a.contains("frame 0"), "{a}");
}
