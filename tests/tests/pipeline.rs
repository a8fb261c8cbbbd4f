//! The real services as separate processes over real iceoryx2 shared memory: each test has its
//! own prefix and temp dir, waits on events with a watchdog deadline, never on fixed sleeps.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use sketchgrasp_ipc_types::{names, GraspOutcome};
use sketchgrasp_service_runtime::{remove_run_leftovers, run_leftovers, Flow, Runtime, Wake};

const NODE: &str = env!("CARGO_BIN_EXE_sketchgrasp-e2e-node");
const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/tiny-model.toml");
/// Watchdog: a test fails when no outcome arrives for this long.
const WATCHDOG: Duration = Duration::from_secs(120);

struct Graph {
    children: Vec<(String, Child)>,
    lines: Option<std::sync::mpsc::Sender<String>>,
}

impl Graph {
    fn spawn(&mut self, service: &str, prefix: &str, args: &[&str]) {
        let child = Command::new(NODE)
            .arg(service)
            .args(["--prefix", prefix])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn a service");
        let mut child = child;
        let stderr = child.stderr.take().expect("piped");
        let tx = self.lines.clone().expect("a line channel");
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                eprintln!("{line}");
                let _ = tx.send(line);
            }
        });
        self.children.push((service.to_string(), child));
    }

    /// SIGINT to all, then wait; returns each service's stdout.
    fn shutdown(mut self) -> Vec<(String, String, bool)> {
        for (_, c) in &self.children {
            // SAFETY: kill(2) with a pid we spawned and still own (not yet waited on).
            unsafe { libc::kill(c.id() as i32, libc::SIGINT) };
        }
        self.children
            .drain(..)
            .map(|(n, c)| {
                let out = c.wait_with_output().expect("wait for a service");
                (
                    n,
                    String::from_utf8_lossy(&out.stdout).into_owned(),
                    out.status.success(),
                )
            })
            .collect()
    }
}

impl Drop for Graph {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn model_args() -> Vec<&'static str> {
    vec!["--random-weights", "7", "--model-config", TINY]
}

#[test]
fn frames_flow_the_query_switches_and_shutdown_leaves_nothing() {
    let prefix = format!("sge2e_flow_{}_", std::process::id());
    let rt = Runtime::new(&prefix, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let mut g = Graph {
        children: vec![],
        lines: Some(tx),
    };
    g.spawn(
        "camera",
        &prefix,
        &["--width", "160", "--height", "128", "--lockstep"],
    );
    g.spawn("sketch-encoder", &prefix, &model_args());
    let mut ie = model_args();
    ie.extend(["--max-width", "160", "--max-height", "128"]);
    g.spawn("image-encoder", &prefix, &ie);
    g.spawn("grasp-detector", &prefix, &model_args());
    g.spawn("grasp-executor", &prefix, &[]);
    // The loop starts once every stage has its ports (its "ready" line), so frame 0 is not
    // published into a half-built graph.
    let mut ready = 0;
    while ready < 5 {
        let line = rx
            .recv_timeout(WATCHDOG)
            .expect("watchdog: services did not become ready");
        ready += line.contains(" ready") as usize;
    }
    // Frames 0..3 for the banana, 3..6 for the cup.
    g.spawn(
        "sketch-source",
        &prefix,
        &[
            "--sketch",
            "builtin:banana",
            "--sketch",
            "builtin:cup",
            "--every",
            "3",
            "--lockstep",
            "--frames",
            "6",
        ],
    );
    let mut seen = std::collections::BTreeMap::new();
    let mut timed_out = false;
    rt.run(&[outcomes.wait_with_deadline(WATCHDOG)], None, |w| {
        match w {
            Wake::Input(_) => {
                while let Ok(Some(s)) = outcomes.subscriber.receive() {
                    let h = s.user_header();
                    seen.insert(h.seq, (h.category.as_str().to_string(), h.query_id));
                }
            }
            Wake::Deadline(_) => {
                timed_out = true;
                return Flow::Stop;
            }
            _ => {}
        }
        if seen.len() >= 6 {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })
    .unwrap();
    assert!(!timed_out, "watchdog: outcomes so far {seen:?}");
    let cats: Vec<&str> = (0..6).map(|s| seen[&s].0.as_str()).collect();
    assert_eq!(cats, ["banana", "banana", "banana", "cup", "cup", "cup"]);
    assert!(seen[&0].1 < seen[&5].1, "the switch gives a new query id");

    let outputs = g.shutdown();
    for (name, _, ok) in &outputs {
        assert!(ok, "{name} did not exit cleanly on SIGINT");
    }
    // Zero-copy proof: every map the detector used was read inside this run's /dev/shm file.
    let det = &outputs
        .iter()
        .find(|(n, _, _)| n == "grasp-detector")
        .unwrap()
        .1;
    let stats = det
        .lines()
        .find(|l| l.contains("in_place="))
        .expect("detector stats");
    let field = |k: &str| -> u64 {
        stats
            .split_whitespace()
            .find_map(|f| f.strip_prefix(k))
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(field("in_place=") >= 6, "{stats}");
    assert_eq!(field("copied="), 0, "{stats}");
    drop(outcomes);
    drop(rt);
    remove_run_leftovers(&prefix).unwrap();
    assert_eq!(run_leftovers(&prefix), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_killed_image_encoder_is_restarted_and_frames_flow_again() {
    let prefix = format!("sge2e_kill_{}_", std::process::id());
    let rt = Runtime::new(&prefix, "test").unwrap();
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let mut g = Graph {
        children: vec![],
        lines: Some(tx),
    };
    let mut ie = model_args();
    ie.extend(["--max-width", "160", "--max-height", "128"]);
    g.spawn(
        "camera",
        &prefix,
        &["--width", "160", "--height", "128", "--lockstep"],
    );
    g.spawn("sketch-encoder", &prefix, &model_args());
    g.spawn("image-encoder", &prefix, &ie);
    g.spawn("grasp-detector", &prefix, &model_args());
    g.spawn("grasp-executor", &prefix, &[]);
    let mut ready = 0;
    while ready < 5 {
        let line = rx
            .recv_timeout(WATCHDOG)
            .expect("watchdog: services did not become ready");
        ready += line.contains(" ready") as usize;
    }
    // A short frame timeout: the frame lost with the killed encoder is skipped quickly.
    g.spawn(
        "sketch-source",
        &prefix,
        &[
            "--sketch",
            "builtin:banana",
            "--lockstep",
            "--frame-timeout-ms",
            "500",
        ],
    );
    // Waits until an outcome with seq >= `until` arrives; returns the largest seq seen.
    let wait_for = |until: u64| -> u64 {
        let mut last = None;
        let mut timed_out = false;
        rt.run(&[outcomes.wait_with_deadline(WATCHDOG)], None, |w| {
            match w {
                Wake::Input(_) => {
                    while let Ok(Some(s)) = outcomes.subscriber.receive() {
                        last = last.max(Some(s.user_header().seq));
                    }
                }
                Wake::Deadline(_) => {
                    timed_out = true;
                    return Flow::Stop;
                }
                _ => {}
            }
            if last.is_some_and(|l| l >= until) {
                Flow::Stop
            } else {
                Flow::Continue
            }
        })
        .unwrap();
        assert!(
            !timed_out,
            "watchdog: last outcome {last:?}, waiting for {until}"
        );
        last.unwrap()
    };
    let before = wait_for(2);
    let i = g
        .children
        .iter()
        .position(|(n, _)| n == "image-encoder")
        .unwrap();
    let (_, mut victim) = g.children.remove(i);
    victim.kill().unwrap(); // SIGKILL: no cleanup of its shared memory or ports
    victim.wait().unwrap();
    // The restart: a fresh image encoder on the same prefix cleans the dead node and takes over.
    g.spawn("image-encoder", &prefix, &ie);
    let after = wait_for(before + 3);
    assert!(after >= before + 3);
    let outputs = g.shutdown();
    for (name, _, ok) in &outputs {
        assert!(ok, "{name} did not exit cleanly on SIGINT");
    }
    drop(outcomes);
    drop(rt);
    remove_run_leftovers(&prefix).unwrap();
    assert_eq!(run_leftovers(&prefix), Vec::<std::path::PathBuf>::new());
}
