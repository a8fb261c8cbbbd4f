//! One child process: spawning it in its own process group, signalling it without ever hitting
//! a recycled pid, and a waiter thread that reports its exit.
//!
//! The waiter first waits with `WNOWAIT`, so the exited child stays a zombie and its pid (which
//! is also its process-group id) cannot be reused; it then kills whatever is left in the group
//! (a node's leftover children must not outlive it, or a restart would duplicate them), marks
//! the slot dead under the lock that [`ProcSlot::signal`] takes, and only then reaps.

use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How long an exit report waits for the node's output pipes to reach end-of-file.
const OUTPUT_DRAIN_LIMIT: Duration = Duration::from_secs(1);

/// How a node's process ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ExitKind {
    /// Exited with this code.
    Code(i32),
    /// Killed by this signal.
    Signal(i32),
    /// The process could not be started (or was killed for missing its ready timeout).
    NotStarted(String),
}

impl ExitKind {
    /// Exit code 0 is the only success.
    pub fn success(&self) -> bool {
        matches!(self, ExitKind::Code(0))
    }
}

impl std::fmt::Display for ExitKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExitKind::Code(c) => write!(f, "exit code {c}"),
            ExitKind::Signal(s) => write!(f, "killed by signal {s} ({})", signal_name(*s)),
            ExitKind::NotStarted(why) => write!(f, "not started: {why}"),
        }
    }
}

/// A short name for the common signals.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGHUP => "SIGHUP",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGUSR1 => "SIGUSR1",
        libc::SIGUSR2 => "SIGUSR2",
        _ => "signal",
    }
}

/// Which output stream a line came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Stdout,
    Stderr,
}

/// What the per-child threads tell the supervisor.
pub(crate) enum ChildMsg {
    Line {
        index: usize,
        generation: u64,
        stream: Stream,
        line: String,
    },
    Exited {
        index: usize,
        generation: u64,
        exit: ExitKind,
    },
}

/// A live (or just exited) child: its pid, and whether it may still be signalled.
#[derive(Debug)]
pub(crate) struct ProcSlot {
    pub pid: i32,
    alive: Mutex<bool>,
}

impl ProcSlot {
    /// Signals the process (`group = false`) or its whole process group. Returns `false` when
    /// the process was already reaped-in-progress (nothing was sent).
    pub fn signal(&self, sig: i32, group: bool) -> std::io::Result<bool> {
        let alive = self.alive.lock().unwrap_or_else(|p| p.into_inner());
        if !*alive {
            return Ok(false);
        }
        let target = if group { -self.pid } else { self.pid };
        // SAFETY: kill has no memory-safety preconditions; the pid is pinned (alive or zombie)
        // while `alive` is true, because the waiter reaps only after clearing it under this lock.
        let rc = unsafe { libc::kill(target, sig) };
        if rc == 0 {
            Ok(true)
        } else {
            let err = std::io::Error::last_os_error();
            // A group whose leader is a zombie and which has no other members reports ESRCH.
            if err.raw_os_error() == Some(libc::ESRCH) {
                Ok(false)
            } else {
                Err(err)
            }
        }
    }
}

/// Everything needed to spawn one incarnation of a node.
pub(crate) struct SpawnSpec<'a> {
    pub index: usize,
    pub generation: u64,
    pub executable: &'a std::path::Path,
    pub args: Vec<String>,
    pub env: Vec<(String, String)>,
    pub cwd: &'a std::path::Path,
}

/// Spawns the child with piped output, its own process group and a parent-death signal, and
/// starts its reader and waiter threads.
pub(crate) fn spawn<M: From<ChildMsg> + Send + 'static>(
    spec: SpawnSpec<'_>,
    tx: &Sender<M>,
) -> std::io::Result<Arc<ProcSlot>> {
    let mut cmd = Command::new(spec.executable);
    cmd.args(&spec.args)
        .envs(spec.env.iter().map(|(k, v)| (k, v)))
        .current_dir(spec.cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Own group: a terminal Ctrl-C reaches only the launcher, which then escalates in order.
        .process_group(0);
    #[cfg(target_os = "linux")]
    {
        // SAFETY: the closure runs between fork and exec and only calls prctl, signal and
        // sigprocmask, which are async-signal-safe; it allocates nothing and touches no locks.
        unsafe {
            cmd.pre_exec(|| {
                // A launcher started in the background (nohup, `&`, a CI runner) inherits SIGINT
                // ignored and would pass that on: nodes must start with default dispositions and
                // nothing blocked, so the SIGINT → SIGTERM → SIGKILL escalation means what it says.
                for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGQUIT] {
                    libc::signal(sig, libc::SIG_DFL);
                }
                let mut none: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut none);
                libc::sigprocmask(libc::SIG_SETMASK, &none, std::ptr::null_mut());
                // If the launcher dies (even by SIGKILL), its nodes die too instead of lingering.
                if libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGKILL as libc::c_ulong,
                    0,
                    0,
                    0,
                ) != 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    let mut child = spawn_retrying(&mut cmd)?;
    let pid = child.id() as i32;
    let slot = Arc::new(ProcSlot {
        pid,
        alive: Mutex::new(true),
    });

    // Each reader holds a clone of `done`; the channel disconnects when both have finished.
    let (done, readers_done) = std::sync::mpsc::channel::<()>();
    let (index, generation) = (spec.index, spec.generation);
    let readers = [
        child.stdout.take().map(|out| {
            start_reader(
                out,
                Stream::Stdout,
                index,
                generation,
                tx.clone(),
                done.clone(),
            )
        }),
        child.stderr.take().map(|err| {
            start_reader(
                err,
                Stream::Stderr,
                index,
                generation,
                tx.clone(),
                done.clone(),
            )
        }),
    ];
    drop(done);
    if let Some(Err(e)) = readers.into_iter().flatten().find(|r| r.is_err()) {
        // Nobody would drain its output: kill and reap it rather than leak it.
        let _ = slot.signal(libc::SIGKILL, true);
        let _ = child.wait();
        return Err(e);
    }
    let waiter_slot = Arc::clone(&slot);
    let waiter_tx = tx.clone();
    let waiter = std::thread::Builder::new()
        .name(format!("launch-wait-{pid}"))
        .spawn(move || {
            let exit = wait_child(child, &waiter_slot);
            // Report the exit after the last output line (a crash's last words matter most),
            // but not later than OUTPUT_DRAIN_LIMIT: a grandchild that left the process group
            // could hold the pipes open forever.
            let deadline = Instant::now() + OUTPUT_DRAIN_LIMIT;
            while let Ok(()) =
                readers_done.recv_timeout(deadline.saturating_duration_since(Instant::now()))
            {
            }
            let _ = waiter_tx.send(
                ChildMsg::Exited {
                    index,
                    generation,
                    exit,
                }
                .into(),
            );
        });
    if let Err(e) = waiter {
        // The child moved into the failed closure and was dropped unreaped; kill it at least.
        let _ = slot.signal(libc::SIGKILL, true);
        return Err(e);
    }
    Ok(slot)
}

/// Spawns, retrying briefly on ETXTBSY: a script that was just written can still be open for
/// writing in a process another thread forked in the meantime (until that process execs).
fn spawn_retrying(cmd: &mut Command) -> std::io::Result<Child> {
    let mut pause = Duration::from_millis(1);
    for _ in 0..8 {
        match cmd.spawn() {
            Err(e) if e.raw_os_error() == Some(libc::ETXTBSY) => {
                std::thread::sleep(pause);
                pause *= 2;
            }
            other => return other,
        }
    }
    cmd.spawn()
}

fn wait_child(mut child: Child, slot: &ProcSlot) -> ExitKind {
    let pid = slot.pid;
    loop {
        // SAFETY: a zeroed siginfo_t is a valid out-parameter; waitid writes into it only.
        let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
        // SAFETY: `info` is a valid, exclusively borrowed siginfo_t for the duration of the call.
        let rc = unsafe {
            libc::waitid(
                libc::P_PID,
                pid as libc::id_t,
                &mut info,
                libc::WEXITED | libc::WNOWAIT,
            )
        };
        if rc == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::EINTR) {
            break;
        }
    }
    // The leader is a zombie now, so `-pid` is still this node's group: sweep its leftovers.
    // SAFETY: kill has no memory-safety preconditions; the group id is pinned by the zombie.
    unsafe {
        libc::kill(-pid, libc::SIGKILL);
    }
    *slot.alive.lock().unwrap_or_else(|p| p.into_inner()) = false;
    match child.wait() {
        Ok(status) => match (status.code(), status.signal()) {
            (Some(code), _) => ExitKind::Code(code),
            (None, Some(sig)) => ExitKind::Signal(sig),
            (None, None) => ExitKind::NotStarted(format!("unknown wait status {status:?}")),
        },
        Err(e) => ExitKind::NotStarted(format!("wait failed: {e}")),
    }
}

fn start_reader<M: From<ChildMsg> + Send + 'static>(
    pipe: impl Read + Send + 'static,
    stream: Stream,
    index: usize,
    generation: u64,
    tx: Sender<M>,
    done: Sender<()>,
) -> std::io::Result<()> {
    let thread = std::thread::Builder::new()
        .name("launch-output".into())
        .spawn(move || {
            let _done = done;
            let mut reader = BufReader::new(pipe);
            let mut buf = Vec::new();
            loop {
                buf.clear();
                match reader.read_until(b'\n', &mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {
                        while buf.last().is_some_and(|&b| b == b'\n' || b == b'\r') {
                            buf.pop();
                        }
                        let line = String::from_utf8_lossy(&buf).into_owned();
                        if tx
                            .send(
                                ChildMsg::Line {
                                    index,
                                    generation,
                                    stream,
                                    line,
                                }
                                .into(),
                            )
                            .is_err()
                        {
                            break;
                        }
                    }
                }
            }
        });
    thread.map(|_| ())
}
