//! Two hosts on one machine: two network namespaces joined by a veth pair (iproute2's `ip`), for
//! running a graph split across hosts (`demo --two-hosts`, `bench ipc --across-hosts`, the
//! two-host tests). Needs root. Everything made is removed on drop: deleting a namespace deletes
//! its end of the veth pair, and with it the pair.

use std::io;
use std::process::{Command, Stdio};

/// Which of the two hosts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    A,
    B,
}

/// The two namespaces, their link and addresses.
#[derive(Debug)]
pub struct TwoHosts {
    /// Namespace names (`ip netns list`).
    pub ns_a: String,
    pub ns_b: String,
    /// The veth ends, `veth_a` inside `ns_a`.
    pub veth_a: String,
    pub veth_b: String,
    pub addr_a: String,
    pub addr_b: String,
    made: Vec<String>,
}

fn ip(args: &[&str]) -> io::Result<()> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| io::Error::new(e.kind(), format!("running `ip` (iproute2): {e}")))?;
    if out.status.success() {
        return Ok(());
    }
    Err(io::Error::other(format!(
        "`ip {}` failed: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    )))
}

/// Whether this process may make network namespaces (it runs as root).
pub fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

impl TwoHosts {
    /// Makes the namespaces `sg<tag>a` / `sg<tag>b` and the link between them (10.77.0.1 in a,
    /// 10.77.0.2 in b). `tag` keeps parallel runs apart; keep it short (interface names hold 15
    /// bytes).
    pub fn create(tag: &str) -> io::Result<Self> {
        if !is_root() {
            return Err(io::Error::new(
                io::ErrorKind::PermissionDenied,
                "two hosts on one machine need network namespaces: run as root",
            ));
        }
        let mut hosts = TwoHosts {
            ns_a: format!("sg{tag}a"),
            ns_b: format!("sg{tag}b"),
            veth_a: format!("sgv{tag}a"),
            veth_b: format!("sgv{tag}b"),
            addr_a: "10.77.0.1".into(),
            addr_b: "10.77.0.2".into(),
            made: Vec::new(),
        };
        // A run killed before its clean-up left these; they are ours by name.
        let _ = ip(&["netns", "del", &hosts.ns_a]);
        let _ = ip(&["netns", "del", &hosts.ns_b]);
        let _ = ip(&["link", "del", &hosts.veth_a]);
        hosts.setup()?;
        Ok(hosts)
    }

    fn setup(&mut self) -> io::Result<()> {
        for ns in [self.ns_a.clone(), self.ns_b.clone()] {
            ip(&["netns", "add", &ns])?;
            self.made.push(ns);
        }
        let (a, b) = (self.veth_a.as_str(), self.veth_b.as_str());
        ip(&["link", "add", a, "type", "veth", "peer", "name", b])?;
        let moved = ip(&["link", "set", a, "netns", &self.ns_a])
            .and_then(|()| ip(&["link", "set", b, "netns", &self.ns_b]));
        if let Err(e) = moved {
            let _ = ip(&["link", "del", a]);
            return Err(e);
        }
        for (ns, dev, addr) in [(&self.ns_a, a, &self.addr_a), (&self.ns_b, b, &self.addr_b)] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(())
    }

    pub fn ns(&self, side: Side) -> &str {
        match side {
            Side::A => &self.ns_a,
            Side::B => &self.ns_b,
        }
    }

    pub fn addr(&self, side: Side) -> &str {
        match side {
            Side::A => &self.addr_a,
            Side::B => &self.addr_b,
        }
    }

    /// `program args…` inside one host's namespace (`ip netns exec`, which execs the program:
    /// the child's pid is the program's).
    pub fn command(&self, side: Side, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", self.ns(side)]).arg(program);
        c
    }

    /// [`TwoHosts::command`] with the program's CLOCK_MONOTONIC `offset_s` seconds ahead of this
    /// machine's (a time namespace, `unshare --time --fork`), as another machine's clock would
    /// be. The child is `unshare`, which ignores SIGINT and SIGTERM: spawn it in its own process
    /// group and signal the group.
    pub fn command_with_clock(
        &self,
        side: Side,
        program: impl AsRef<std::ffi::OsStr>,
        offset_s: u32,
    ) -> Command {
        let mut c = Command::new("ip");
        c.args([
            "netns",
            "exec",
            self.ns(side),
            "unshare",
            "--time",
            "--fork",
        ])
        .arg(format!("--monotonic={offset_s}"))
        .arg("--kill-child=SIGTERM")
        .arg(program);
        c
    }

    /// Cuts (`false`) or restores (`true`) the link, as `ip link set dev … down|up` on host a's end.
    pub fn set_link(&self, up: bool) -> io::Result<()> {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.ns_a, "link", "set", "dev", &self.veth_a, state])
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for ns in self.made.drain(..).rev() {
            if let Err(e) = ip(&["netns", "del", &ns]) {
                eprintln!("[netns] could not remove {ns}: {e}");
            }
        }
    }
}
