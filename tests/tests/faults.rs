//! Faults over real processes under the real launcher: kill -9 of every service in turn, SIGSTOP
//! of a stage for 2 s, a consumer that never reads, and the shared memory of a crashed run
//! present at start. After each fault the frame rate is back to normal within 1 s of the stage
//! being back (no waiting for the sketch source's 5 s frame timeout), at most one frame is lost,
//! and after shutdown nothing of the run is left in /dev/shm: the test removes nothing itself.
//!
//! Prints a table of the recovery times (`cargo test -p sketchgrasp-e2e --test faults --
//! --nocapture`). The same faults with the shipped model at 320×240, as the demo runs it (slow in
//! a debug build, so ignored): `cargo test --release -p sketchgrasp-e2e --test faults --
//! --ignored --nocapture`.

use std::time::{Duration, Instant};

use sketchgrasp_e2e::{launch_pipeline, Launched, Net, Scratch, Services};
use sketchgrasp_ipc_types::{names, GraspOutcome};
use sketchgrasp_service_runtime::{run_leftovers, Flow, Input, Runtime, Wake};

const NODE: &str = env!("CARGO_BIN_EXE_sketchgrasp-e2e-node");
const WATCHDOG: Duration = Duration::from_secs(120);
/// What "back within a second" allows.
const RECOVERY: Duration = Duration::from_secs(1);

/// Outcomes and launcher lines, each with the time the test saw it.
struct Watch<'a> {
    rt: &'a Runtime,
    outcomes: &'a Input<GraspOutcome>,
    launched: Launched,
    seen: Vec<(Instant, u64)>,
    lines: Vec<(Instant, String)>,
}

impl Watch<'_> {
    /// Pumps both streams (waking at least every 20 ms) until `done` holds.
    fn until(&mut self, what: &str, mut done: impl FnMut(&Self) -> bool) {
        let deadline = Instant::now() + WATCHDOG;
        while !done(self) {
            assert!(Instant::now() < deadline, "watchdog: {what}");
            let mut got = Vec::new();
            let outcomes = self.outcomes;
            self.rt
                .run(
                    &[outcomes.wait_with_deadline(Duration::from_millis(20))],
                    None,
                    |w| {
                        if let Wake::Input(_) = w {
                            while let Ok(Some(s)) = outcomes.subscriber.receive() {
                                got.push((Instant::now(), s.user_header().seq));
                            }
                        }
                        Flow::Stop
                    },
                )
                .unwrap();
            self.seen.extend(got);
            while let Ok(line) = self.launched.lines.try_recv() {
                self.lines.push((Instant::now(), line));
            }
        }
    }

    fn line_after(&self, t: Instant, pred: impl Fn(&str) -> bool) -> Option<Instant> {
        self.lines
            .iter()
            .find(|(at, l)| *at >= t && pred(l))
            .map(|(at, _)| *at)
    }

    fn pid_of(&self, node: &str) -> u32 {
        let prefix = format!("[launch] {node}: started, pid");
        self.lines
            .iter()
            .rev()
            .filter(|(_, l)| l.starts_with(&prefix))
            .find_map(|(_, l)| Launched::parse_started_pid(l))
            .unwrap_or_else(|| panic!("no pid for {node}"))
    }

    /// The median gap between outcomes so far: the normal frame interval.
    fn normal_gap(&self) -> Duration {
        let mut gaps: Vec<Duration> = self.seen.windows(2).map(|w| w[1].0 - w[0].0).collect();
        gaps.sort();
        gaps[gaps.len() / 2]
    }
}

/// One fault's figures: from the fault to the stage being back (ready), and from then to the
/// first outcome of a run at normal rate.
struct Recovery {
    fault: String,
    back: Duration,
    first_normal: Duration,
    lost: u64,
}

/// Waits for the outcomes after `back` to run at the normal rate again (three gaps in a row
/// within twice the normal gap, or 100 ms more than it); returns when the first of them came.
fn recovered(w: &mut Watch<'_>, back: Instant, normal: Duration) -> Instant {
    let ok = (normal * 2).max(normal + Duration::from_millis(100));
    let mut first = None;
    w.until("the rate to come back", |w| {
        let after: Vec<Instant> = w
            .seen
            .iter()
            .map(|(t, _)| *t)
            .filter(|t| *t >= back)
            .collect();
        first = after
            .windows(4)
            .find(|win| win.windows(2).all(|g| g[1] - g[0] <= ok))
            .map(|win| win[0]);
        first.is_some()
    });
    first.expect("checked")
}

/// Frames skipped between the outcomes before `t` and the first few after (seq numbers
/// continue across a restart of every stage but the source).
fn lost_frames(w: &Watch<'_>, t: Instant) -> u64 {
    let before = w
        .seen
        .iter()
        .filter(|(at, _)| *at < t)
        .map(|s| s.1)
        .max()
        .unwrap_or(0);
    let mut after: Vec<u64> = w
        .seen
        .iter()
        .filter(|(at, seq)| *at >= t && *seq > before)
        .map(|s| s.1)
        .collect();
    after.sort_unstable();
    after.dedup();
    let first = &after[..after.len().min(4)];
    let Some(&last) = first.last() else {
        return 0;
    };
    (last - before) - first.len() as u64
}

#[test]
fn every_stage_killed_or_stopped_recovers_at_once_and_nothing_is_left_behind() {
    faults_recover(&Net::tiny(), "tiny");
}

#[test]
#[ignore = "the shipped model: run in a release build"]
fn with_the_shipped_model_every_stage_recovers_at_once_and_nothing_is_left_behind() {
    faults_recover(&Net::shipped(), "shipped");
}

/// Runs every fault against the pipeline of `net`, prints the recovery table and asserts it.
fn faults_recover(net: &Net, tag: &str) {
    let prefix = format!("sge2e_faults_{tag}_{}_", std::process::id());
    let dir = Scratch::new("sketchgrasp-e2e-faults-");

    // A crashed run's shared memory under this prefix, present at start.
    let mut crashed = Services::new(NODE, &prefix);
    crashed.spawn("grasp-executor", &[]);
    crashed.wait_lines("grasp-executor ready", 1, WATCHDOG);
    drop(crashed); // SIGKILL: its node, ports and segments stay behind
    assert!(!run_leftovers(&prefix).is_empty());

    // The default 5 s frame timeout: recovery must not depend on it.
    let source = ["--sketch", "builtin:banana", "--lockstep"];
    let launched = launch_pipeline(net, NODE, &dir.0, &prefix, &source, true, true);
    // After the launcher's start, so that it meets the crashed run's leftovers first.
    let rt = Runtime::new(&prefix, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    // A consumer that stops reading: subscribed to the largest and the lossless stream, never
    // read.
    let stalled_frames = rt.slice_input::<u8>(names::CAMERA_FRAME).unwrap();
    let stalled_outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let mut w = Watch {
        rt: &rt,
        outcomes: &outcomes,
        launched,
        seen: vec![],
        lines: vec![],
    };
    w.until("12 outcomes", |w| w.seen.len() >= 12);
    let normal = w.normal_gap();

    let mut table = Vec::new();
    for node in [
        "image-encoder",
        "grasp-detector",
        "sketch-encoder",
        "camera",
        "grasp-executor",
        "sketch-source",
    ] {
        let pid = w.pid_of(node);
        let t_kill = Instant::now();
        // SAFETY: kill(2) on a pid the launcher reported for a node that is running.
        assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0);
        let ready = format!("[launch] {node}: ready");
        w.until(&format!("{node} back"), |w| {
            w.line_after(t_kill, |l| l == ready).is_some()
        });
        let back = w.line_after(t_kill, |l| l == ready).expect("seen");
        let first = recovered(&mut w, back, normal);
        let lost = if node == "sketch-source" {
            0 // a restarted source numbers its frames again
        } else {
            lost_frames(&w, t_kill)
        };
        table.push(Recovery {
            fault: format!("kill -9 {node}"),
            back: back - t_kill,
            first_normal: first.saturating_duration_since(back),
            lost,
        });
    }

    // SIGSTOP a stage for 2 s: it keeps its frame and goes on with it.
    let pid = w.pid_of("image-encoder");
    let t_stop = Instant::now();
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGSTOP) }, 0);
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGCONT) }, 0);
    let back = Instant::now();
    let first = recovered(&mut w, back, normal);
    table.push(Recovery {
        fault: "SIGSTOP image-encoder 2 s".into(),
        back: back - t_stop,
        first_normal: first.saturating_duration_since(back),
        lost: lost_frames(&w, t_stop),
    });

    println!(
        "{tag} model, {}x{}: normal frame interval {normal:?}",
        net.width, net.height
    );
    println!("| fault | stage back after | first normal-rate outcome after that | frames lost |");
    println!("|---|---|---|---|");
    for r in &table {
        println!(
            "| {} | {:.0} ms | {:.0} ms | {} |",
            r.fault,
            r.back.as_secs_f64() * 1e3,
            r.first_normal.as_secs_f64() * 1e3,
            r.lost
        );
    }
    for r in &table {
        assert!(
            r.first_normal <= RECOVERY && r.lost <= 1,
            "{}: normal rate {:?} after the stage was back, {} frame(s) lost",
            r.fault,
            r.first_normal,
            r.lost
        );
    }
    assert!(
        !w.lines
            .iter()
            .any(|(_, l)| l.contains("ExceedsMaxBorrows") || l.contains("no outcome for frame")),
        "no receive errors, and the frame timeout never needed"
    );

    // Shutdown: this test's node goes first, so the launcher is the run's last process and
    // must leave nothing behind.
    let Watch { mut launched, .. } = w;
    drop((outcomes, stalled_frames, stalled_outcomes));
    drop(rt);
    let status = launched.interrupt(WATCHDOG);
    assert!(status.success(), "launcher exit: {status:?}");
    // After the kills iceoryx2 left one node's monitor files and a port tag in
    // /tmp/iceoryx2/nodes, with the node's details gone; the launcher, the run's last process,
    // now removes such nodes (`remove_invisible_nodes`).
    assert_eq!(run_leftovers(&prefix), Vec::<std::path::PathBuf>::new());
}
