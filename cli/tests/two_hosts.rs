//! `sketchgrasp demo --two-hosts` as a user runs it (the tiny fixture architecture with random
//! weights, debug build): its frames and hit rate equal the one-host demo's with the same seed;
//! Ctrl-C mid-run leaves no network namespace, process or shared-memory file behind; as a user
//! who is not root it refuses with a clear error. Needs root (CI runs as root); elsewhere the
//! tests say they were skipped.

use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use sketchgrasp_e2e::forward_lines;

const EXE: &str = env!("CARGO_BIN_EXE_sketchgrasp");
const TINY: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/tiny-model.toml"
);

fn root() -> bool {
    if sketchgrasp_launch::netns::is_root() {
        return true;
    }
    eprintln!("skipped: demo --two-hosts needs root (network namespaces)");
    false
}

fn demo(extra: &[&str]) -> (String, String) {
    let out = Command::new(EXE)
        .args(["demo", "--random-weights", "1", "--model-config", TINY])
        .args(["--width", "160", "--height", "128", "--frames", "6"])
        .args(extra)
        .output()
        .expect("run the demo");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    );
    assert!(out.status.success(), "{extra:?}: {stderr}");
    (stdout, stderr)
}

fn netns() -> String {
    let out = Command::new("ip").args(["netns", "list"]).output().unwrap();
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[test]
fn two_hosts_demo_gives_the_one_host_demos_frames_and_hit_rate() {
    if !root() {
        return;
    }
    let (one, _) = demo(&[]);
    let (two, log) = demo(&["--two-hosts"]);
    let pick = |s: &str| -> Vec<String> {
        s.lines()
            .filter(|l| l.starts_with("frame ") || l.starts_with("hit rate"))
            .map(str::to_string)
            .collect()
    };
    assert_eq!(pick(&two), pick(&one));
    assert_eq!(pick(&one).len(), 7);
    assert!(
        two.contains("image/features crossed from host a to host b"),
        "{two}"
    );
    assert!(
        log.contains("bridge ready: host a answers, clock offset"),
        "{log}"
    );
    let ns = log
        .split("network namespace ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .unwrap()
        .to_string();
    assert!(!netns().contains(&ns), "{ns} left behind");
}

#[test]
fn ctrl_c_removes_the_namespaces_processes_and_shared_memory() {
    if !root() {
        return;
    }
    let mut child = Command::new(EXE)
        .args(["demo", "--random-weights", "1", "--model-config", TINY])
        .args([
            "--width",
            "160",
            "--height",
            "128",
            "--frames",
            "100000",
            "--two-hosts",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, lines) = mpsc::channel();
    forward_lines(child.stderr.take().unwrap(), tx);
    let deadline = Instant::now() + Duration::from_secs(240);
    let mut log = Vec::new();
    // Frames flow once host b's bridge has found host a.
    while !log
        .iter()
        .any(|l: &String| l.contains("bridge ready: host a answers"))
    {
        assert!(Instant::now() < deadline, "{log:#?}");
        if let Ok(l) = lines.recv_timeout(Duration::from_millis(100)) {
            log.push(l);
        }
    }
    std::thread::sleep(Duration::from_secs(1));
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = child.wait().unwrap();
    while let Ok(l) = lines.recv_timeout(Duration::from_secs(5)) {
        log.push(l);
    }
    let log = log.join("\n");
    assert!(!status.success(), "{log}");
    assert!(log.contains("interrupted"), "{log}");
    let pid = child.id();
    let ns = format!("sg{}a", pid % 100_000);
    assert!(!netns().contains(&ns), "{ns} left behind");
    for host in ["a", "b"] {
        let left = sketchgrasp_service_runtime::run_leftovers(&format!("sgdemo2{host}_{pid}_"));
        assert!(left.is_empty(), "{left:?}");
    }
    let ps = Command::new("pgrep")
        .args(["-f", &format!("sgdemo2a_{pid}_")])
        .output()
        .unwrap();
    assert!(ps.stdout.is_empty(), "host a's processes outlived the demo");
}

#[test]
fn not_root_it_refuses_and_says_why() {
    if !root() {
        return;
    }
    // As the unprivileged `nobody`, the way a user without sudo runs it.
    let out = Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", EXE])
        .args([
            "demo",
            "--random-weights",
            "1",
            "--model-config",
            TINY,
            "--two-hosts",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("--two-hosts makes two network namespaces"),
        "{stderr}"
    );
    assert!(stderr.contains("run it as root"), "{stderr}");
}
