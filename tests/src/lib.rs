//! Helpers for the multi-process end-to-end tests (the tests are in tests/): spawning services
//! directly ([`Services`]), or a graph file run by the real launcher in its own process
//! ([`Launched`]), and waiting for outcomes with a watchdog deadline, never on fixed sleeps.
//!
//! The service executable is the `sketchgrasp-e2e-node` multi-call binary; tests pass its path
//! (`env!("CARGO_BIN_EXE_sketchgrasp-e2e-node")`, which only integration tests can see).

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::Duration;

use sketchgrasp_ipc_types::{GraspOutcome, Header};
use sketchgrasp_service_runtime::{Flow, Input, Runtime, Wake};

/// The tiny architecture the tests run with random weights.
pub const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/tiny-model.toml");

/// Model flags of the encoders and the detector: the tiny fixture with random weights.
pub fn model_args() -> Vec<String> {
    ["--random-weights", "7", "--model-config", TINY]
        .map(String::from)
        .to_vec()
}

/// Small frames keep the tests fast.
pub const WIDTH: u32 = 160;
pub const HEIGHT: u32 = 128;

/// The network a pipeline graph runs: its model flags and the camera's frame size.
pub struct Net {
    pub model: Vec<String>,
    pub width: u32,
    pub height: u32,
}

impl Net {
    /// The tiny fixture with random weights at [`WIDTH`]×[`HEIGHT`]: what the tests run.
    pub fn tiny() -> Self {
        Net {
            model: model_args(),
            width: WIDTH,
            height: HEIGHT,
        }
    }

    /// The shipped model at the size it was trained for (320×240), as the demo runs it.
    pub fn shipped() -> Self {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default");
        Net {
            model: vec!["--model".into(), dir.into()],
            width: 320,
            height: 240,
        }
    }
}

pub mod recv;

/// Forwards every line of `r` (echoed to stderr, so a failing test shows it) into `tx`.
pub fn forward_lines(r: impl std::io::Read + Send + 'static, tx: Sender<String>) {
    forward_picked(r, tx, |line| Some(line.to_string()));
}

/// Echoes every line of `r` to stderr and sends what `pick` makes of it, where it makes one.
pub fn forward_picked<T: Send + 'static>(
    r: impl std::io::Read + Send + 'static,
    tx: Sender<T>,
    pick: impl Fn(&str) -> Option<T> + Send + 'static,
) {
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(r).lines().map_while(Result::ok) {
            eprintln!("{line}");
            if let Some(item) = pick(&line) {
                let _ = tx.send(item);
            }
        }
    });
}

/// A child process, SIGKILLed and reaped when this is dropped unless taken out first (a test
/// that panics leaves nothing running).
pub struct ChildGuard(pub Option<Child>);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// SIGKILLs a process that is still running `timeout` after [`Watchdog::arm`], unless disarmed
/// first.
pub struct Watchdog {
    done: Sender<()>,
    guard: std::thread::JoinHandle<bool>,
}

impl Watchdog {
    pub fn arm(pid: u32, timeout: Duration) -> Self {
        let (done, wait) = mpsc::channel::<()>();
        let guard = std::thread::spawn(move || {
            let fired = wait.recv_timeout(timeout) == Err(RecvTimeoutError::Timeout);
            if fired {
                // SAFETY: kill(2) takes no pointers; `pid` is a process the test spawned and is
                // still waiting on (the watchdog is disarmed as soon as that wait returns).
                unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            }
            fired
        });
        Watchdog { done, guard }
    }

    /// Stops the watchdog; whether it had fired (and killed the process).
    pub fn disarm(self) -> bool {
        drop(self.done);
        self.guard.join().unwrap_or(true)
    }
}

/// Services spawned directly by the test, one process each; stderr lines go to one channel.
pub struct Services {
    node: String,
    prefix: String,
    children: Vec<(String, Child)>,
    tx: Sender<String>,
    /// Every stderr line of every service.
    pub lines: Receiver<String>,
}

impl Services {
    pub fn new(node: &str, prefix: &str) -> Self {
        let (tx, lines) = mpsc::channel();
        Services {
            node: node.to_string(),
            prefix: prefix.to_string(),
            children: vec![],
            tx,
            lines,
        }
    }

    pub fn spawn(&mut self, service: &str, args: &[&str]) {
        let mut child = Command::new(&self.node)
            .arg(service)
            .args(["--prefix", &self.prefix])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn a service");
        forward_lines(child.stderr.take().expect("piped"), self.tx.clone());
        self.children.push((service.to_string(), child));
    }

    /// Waits until `n` more stderr lines contain `needle`.
    pub fn wait_lines(&self, needle: &str, n: usize, timeout: Duration) -> Vec<String> {
        let mut seen = Vec::new();
        while seen.len() < n {
            let line = self.lines.recv_timeout(timeout).unwrap_or_else(|_| {
                panic!("watchdog: {} of {n} lines with {needle:?}", seen.len())
            });
            if line.contains(needle) {
                seen.push(line);
            }
        }
        seen
    }

    /// SIGINT to all, then waits; returns each service's name, stdout and whether it exited 0.
    pub fn shutdown(mut self) -> Vec<(String, String, bool)> {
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

impl Drop for Services {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A TOML basic string.
fn quote(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// The pipeline as a launch graph file: every stage of the e2e node binary, `on-failure`
/// restarts, ready on each service's "ready" line, and the sketch source (with
/// `sketch_source_args`) started last, once the rest is ready. `clean_stale_shm = false` leaves
/// dead nodes' iceoryx2 resources to the nodes themselves.
pub fn pipeline_graph(
    node: &str,
    prefix: &str,
    sketch_source_args: &[String],
    clean_stale_shm: bool,
) -> String {
    let net = Net::tiny();
    pipeline_graph_with(
        &net,
        node,
        prefix,
        sketch_source_args,
        clean_stale_shm,
        false,
    )
}

/// [`pipeline_graph`], with the sketch source restarted on failure too when `source_restarts`
/// (the fault tests kill every node), for the network `net`.
pub fn pipeline_graph_with(
    net: &Net,
    node: &str,
    prefix: &str,
    sketch_source_args: &[String],
    clean_stale_shm: bool,
    source_restarts: bool,
) -> String {
    let (w, h) = (net.width.to_string(), net.height.to_string());
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let stages: [(&str, Vec<String>, &str, &str); 6] = [
        (
            "camera",
            s(&["--width", &w, "--height", &h, "--lockstep"]),
            "\"sketch/query\"",
            "\"camera/frame\"",
        ),
        (
            "sketch-encoder",
            net.model.clone(),
            "\"sketch/query\"",
            "\"sketch/features\"",
        ),
        (
            "image-encoder",
            [
                net.model.clone(),
                s(&["--max-width", &w, "--max-height", &h]),
            ]
            .concat(),
            "\"camera/frame\"",
            "\"image/features\"",
        ),
        (
            "grasp-detector",
            net.model.clone(),
            "\"image/features\", \"sketch/features\"",
            "\"grasp/detections\"",
        ),
        (
            "grasp-executor",
            vec![],
            "\"grasp/detections\", \"camera/frame\"",
            "\"grasp/command\", \"grasp/outcome\"",
        ),
        (
            "sketch-source",
            sketch_source_args.to_vec(),
            "\"grasp/outcome\"",
            "\"sketch/query\"",
        ),
    ];
    let mut out = format!(
        "[graph]\nname = \"e2e\"\nprefix = {}\nsigint_grace_s = 10.0\nsigterm_grace_s = 3.0\nclean_stale_shm = {clean_stale_shm}\n",
        quote(prefix)
    );
    for (name, args, inputs, outputs) in stages {
        let argv: Vec<String> = [s(&[name, "--prefix", "{prefix}", "--name", "{node}"]), args]
            .concat()
            .iter()
            .map(|a| quote(a))
            .collect();
        let restarts =
            "restart = \"on-failure\"\nrestart_delay_s = 0.2\nmax_restarts = 3\nrestart_window_s = 60.0\n";
        let after = "after = [\"camera\", \"sketch-encoder\", \"image-encoder\", \"grasp-detector\", \"grasp-executor\"]\n";
        let policy = match (name, source_restarts) {
            ("sketch-source", false) => format!("restart = \"never\"\n{after}"),
            ("sketch-source", true) => format!("{restarts}{after}"),
            _ => restarts.to_string(),
        };
        out += &format!(
            "\n[[node]]\nname = \"{name}\"\nexecutable = {}\nargs = [{}]\n{policy}inputs = [{inputs}]\noutputs = [{outputs}]\nready = {{ log_line = \"{name} ready\", timeout_s = 120.0 }}\n",
            quote(node),
            argv.join(", "),
        );
    }
    out
}

/// The pipeline graph `graph` split across two hosts as the two-host demo splits it: camera and
/// image encoder on host `a` (its bridge listening on `addr_a`), the rest on `b` (dialling
/// it); the bridge is `node bridge`, the link's token in `token_file`.
pub fn split_across_hosts(graph: &str, node: &str, addr_a: &str, token_file: &Path) -> String {
    use sketchgrasp_launch::hosts::{place_nodes, two_host_tables};
    let token = token_file.display().to_string();
    place_nodes(graph, |name| match name {
        "camera" | "image-encoder" => "a",
        _ => "b",
    }) + &two_host_tables(node, &["bridge"], &token, addr_a, 7447)
}

/// Writes a link token file (mode 0600) holding `token`.
pub fn write_token(path: &Path, token: &str) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::write(path, format!("{token}\n")).expect("write the token file");
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).expect("chmod 600");
}

/// Writes [`pipeline_graph_with`] as `DIR/graph.toml` and runs the launcher on it.
pub fn launch_pipeline(
    net: &Net,
    node: &str,
    dir: &Path,
    prefix: &str,
    sketch_source_args: &[&str],
    clean_stale_shm: bool,
    source_restarts: bool,
) -> Launched {
    let source: Vec<String> = sketch_source_args.iter().map(|a| a.to_string()).collect();
    let file = dir.join("graph.toml");
    let graph = pipeline_graph_with(net, node, prefix, &source, clean_stale_shm, source_restarts);
    std::fs::write(&file, graph).expect("write the graph file");
    Launched::start(node, &file)
}

/// The launcher (`sketchgrasp-e2e-node launch FILE`, the same code path as
/// `sketchgrasp launch FILE`) in its own process, so that SIGINT reaches it and not the test.
/// Its stderr (lifecycle events `[launch] ...` and the nodes' `[node] ...` lines) goes to
/// [`Launched::lines`]. Dropping it SIGKILLs the launcher; its nodes die with it
/// (`PR_SET_PDEATHSIG`).
pub struct Launched {
    child: ChildGuard,
    /// Every line the launcher printed (stdout and stderr).
    pub lines: Receiver<String>,
    /// Every line consumed so far by the `wait_*` methods, for failure messages and checks.
    pub log: Vec<String>,
    /// Signals go to the child's process group.
    group: bool,
}

impl Launched {
    pub fn start(node: &str, graph_file: &Path) -> Self {
        let mut command = Command::new(node);
        command.arg("launch").arg(graph_file);
        Self::spawn(command)
    }

    /// The launcher as `command` runs it (e.g. inside a network namespace).
    pub fn spawn(command: Command) -> Self {
        Self::spawn_with(command, false)
    }

    /// [`Launched::spawn`] in a process group of its own, which [`Launched::interrupt`] signals
    /// as a whole (for a launcher behind a wrapper that does not pass signals on).
    pub fn spawn_group(mut command: Command) -> Self {
        use std::os::unix::process::CommandExt;
        command.process_group(0);
        Self::spawn_with(command, true)
    }

    fn spawn_with(mut command: Command, group: bool) -> Self {
        let mut child = command
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn the launcher");
        let (tx, lines) = mpsc::channel();
        forward_lines(child.stdout.take().expect("piped"), tx.clone());
        forward_lines(child.stderr.take().expect("piped"), tx);
        Launched {
            child: ChildGuard(Some(child)),
            lines,
            log: vec![],
            group,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.0.as_ref().expect("running").id()
    }

    /// Waits for a line for which `pred` holds and returns it; panics after `timeout`.
    pub fn wait_line(&mut self, timeout: Duration, mut pred: impl FnMut(&str) -> bool) -> String {
        match recv::recv_until(&self.lines, &mut self.log, timeout, |l| pred(l)) {
            Ok(line) => line,
            Err(RecvTimeoutError::Timeout) => panic!("watchdog: no such line in {timeout:?}"),
            Err(RecvTimeoutError::Disconnected) => panic!("the launcher's output ended"),
        }
    }

    /// Takes the lines that arrived so far into [`Launched::log`], without waiting.
    pub fn drain(&mut self) {
        while let Ok(line) = self.lines.try_recv() {
            self.log.push(line);
        }
    }

    /// The pid in the launcher's `[launch] NODE: started, pid N` line.
    pub fn parse_started_pid(line: &str) -> Option<u32> {
        let rest = line.split(": started, pid ").nth(1)?;
        rest.split(|c: char| !c.is_ascii_digit())
            .next()?
            .parse()
            .ok()
    }

    /// SIGINT to the launcher (as Ctrl-C would), then waits for it to exit; SIGKILLs it when
    /// it takes longer than `timeout`.
    pub fn interrupt(&mut self, timeout: Duration) -> ExitStatus {
        let mut child = self.child.0.take().expect("running");
        let target = if self.group {
            -(child.id() as i32)
        } else {
            child.id() as i32
        };
        // SAFETY: kill(2) with a pid (or the group) we spawned and have not waited on yet.
        unsafe { libc::kill(target, libc::SIGINT) };
        let watchdog = Watchdog::arm(child.id(), timeout);
        let status = child.wait().expect("wait for the launcher");
        let killed = watchdog.disarm();
        assert!(
            !killed,
            "watchdog: the launcher did not exit within {timeout:?} of SIGINT"
        );
        self.drain_until_closed();
        status
    }

    /// After the launcher exited: its last lines (the output threads end with the pipes).
    fn drain_until_closed(&mut self) {
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.log.push(line);
        }
    }
}

/// Drains `outcomes` into `f` until `f` returns true (then `Ok`), or no outcome came for
/// `watchdog` (then `Err` with a message).
pub fn wait_outcomes(
    rt: &Runtime,
    outcomes: &Input<GraspOutcome>,
    watchdog: Duration,
    mut f: impl FnMut(&Header) -> bool,
) -> Result<(), String> {
    let mut done = false;
    let mut timed_out = false;
    rt.run(&[outcomes.wait_with_deadline(watchdog)], None, |w| {
        match w {
            Wake::Input(_) => {
                while let Ok(Some(s)) = outcomes.subscriber.receive() {
                    done |= f(s.user_header());
                }
            }
            Wake::Deadline(_) => {
                timed_out = true;
                return Flow::Stop;
            }
            _ => {}
        }
        if done {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })
    .map_err(|e| format!("{e:?}"))?;
    if timed_out {
        return Err(format!("watchdog: no outcome for {watchdog:?}"));
    }
    if !done {
        return Err("interrupted".into());
    }
    Ok(())
}

/// A scratch directory with a unique name, removed on drop.
pub struct Scratch(pub std::path::PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("{tag}{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create a scratch dir");
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
