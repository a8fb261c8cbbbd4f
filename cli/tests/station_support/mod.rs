//! Helpers of the station tests: a `sketchgrasp station` process on the tiny fixture model, a
//! plain HTTP/1.1 client, and a minimal W3C WebDriver client for chromedriver (the few commands
//! the browser test needs, over the same client: no async runtime, no extra crates).

#![allow(dead_code)] // each test binary uses part of this

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use sketchgrasp_e2e::{forward_lines, forward_picked, ChildGuard};

pub const EXE: &str = env!("CARGO_BIN_EXE_sketchgrasp");
pub const TINY: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/tiny-model.toml"
);

/// A running `sketchgrasp station`; SIGKILLed if a test panics before [`Station::stop`].
pub struct Station {
    child: ChildGuard,
    pub url: String,
    pub port: u16,
    pub token: String,
    pub prefix: String,
    /// stderr lines (node logs), also echoed.
    pub lines: mpsc::Receiver<String>,
}

impl Station {
    /// Starts it on any free page port with the tiny random network at 160×128 and waits for the
    /// `station: URL` line.
    pub fn start(extra: &[&str]) -> Station {
        let mut child = Command::new(EXE)
            .args(["station", "--port", "0", "--random-weights", "7"])
            .args(["--model-config", TINY, "--width", "160", "--height", "128"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn sketchgrasp station");
        let prefix = format!("sgstation_{}_", child.id());
        let (url_tx, url_rx) = mpsc::channel();
        forward_picked(child.stdout.take().expect("piped"), url_tx, |line| {
            line.strip_prefix("station: ").map(str::to_string)
        });
        let (tx, lines) = mpsc::channel();
        forward_lines(child.stderr.take().expect("piped"), tx);
        let mut station = Station {
            child: ChildGuard(Some(child)),
            url: String::new(),
            port: 0,
            token: String::new(),
            prefix,
            lines,
        };
        let url = url_rx
            .recv_timeout(Duration::from_secs(180))
            .expect("`station: URL` within 180 s");
        let rest = url
            .strip_prefix("http://127.0.0.1:")
            .expect("a loopback URL");
        let (port, token) = rest.split_once("/?token=").expect("URL with a token");
        station.port = port.parse().expect("a port");
        station.token = token.to_string();
        station.url = url;
        station
    }

    pub fn pid(&self) -> u32 {
        self.child.0.as_ref().map_or(0, Child::id)
    }

    /// `GET path` with the token as a query parameter.
    pub fn get(&self, path: &str) -> (u16, Vec<u8>) {
        let sep = if path.contains('?') { '&' } else { '?' };
        http(
            self.port,
            "GET",
            &format!("{path}{sep}token={}", self.token),
            &[],
            b"",
        )
    }

    pub fn state(&self) -> Value {
        let (status, body) = self.get("/api/state");
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
        serde_json::from_slice(&body).expect("state is JSON")
    }

    /// `POST /api/sketch` with the token in the header.
    pub fn post_sketch(&self, body: &[u8]) -> (u16, Value) {
        let (status, body) = http(
            self.port,
            "POST",
            "/api/sketch",
            &[("X-Station-Token", &self.token)],
            body,
        );
        (status, serde_json::from_slice(&body).unwrap_or(Value::Null))
    }

    /// Polls the state until `pred` holds.
    pub fn wait_state(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&Value) -> bool,
    ) -> Value {
        let end = Instant::now() + timeout;
        loop {
            let s = self.state();
            if pred(&s) {
                return s;
            }
            assert!(
                Instant::now() < end,
                "no {what} in {timeout:?}; last state {s}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// SIGINT, then checks the exit status and that nothing of the run is left in /dev/shm.
    pub fn stop(mut self) {
        let mut child = self.child.0.take().expect("running");
        // SAFETY: kill(2) with a pid this test spawned and has not reaped.
        unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
        let end = Instant::now() + Duration::from_secs(30);
        let status = loop {
            if let Some(s) = child.try_wait().expect("wait") {
                break s;
            }
            if Instant::now() > end {
                let _ = child.kill();
                panic!("sketchgrasp station did not stop within 30 s of SIGINT");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        assert!(status.success(), "station exited with {status}");
        let left = sketchgrasp_service_runtime::run_leftovers(&self.prefix);
        assert!(left.is_empty(), "left behind: {left:?}");
    }
}

/// One HTTP/1.1 request on a fresh connection; the status and the body.
pub fn http(
    port: u16,
    method: &str,
    target: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    s.set_write_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut head = format!(
        "{method} {target} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        head += &format!("{k}: {v}\r\n");
    }
    head += "\r\n";
    s.write_all(head.as_bytes()).expect("write head");
    // A refused body may be cut short by the server; the response still comes.
    let _ = s.write_all(body);
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let end = out
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no response head: {:?}", String::from_utf8_lossy(&out)));
    let head = String::from_utf8_lossy(&out[..end]).into_owned();
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("bad status line: {head}"));
    (status, out[end + 4..].to_vec())
}

/// A free loopback port (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// chromedriver and one headless Chromium session; both end on drop.
pub struct Browser {
    driver: Child,
    port: u16,
    session: String,
    profile: tempfile::TempDir,
}

pub const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
pub const CHROMIUM: &str = "/usr/bin/chromium";

impl Browser {
    pub fn start() -> Browser {
        assert!(
            std::path::Path::new(CHROMEDRIVER).exists() && std::path::Path::new(CHROMIUM).exists(),
            "{CHROMEDRIVER} or {CHROMIUM} is missing: run scripts/setup.sh (Debian's chromium and chromium-driver)"
        );
        let port = free_port();
        let driver = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn chromedriver");
        let profile = tempfile::tempdir().expect("a profile dir");
        let mut b = Browser {
            driver,
            port,
            session: String::new(),
            profile,
        };
        let end = Instant::now() + Duration::from_secs(30);
        while !matches!(b.try_call("GET", "/status", None), Some(v) if v["ready"] == true) {
            assert!(Instant::now() < end, "chromedriver not ready in 30 s");
            std::thread::sleep(Duration::from_millis(100));
        }
        let args = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--disable-quic",
            "--window-size=1400,900",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([format!("--user-data-dir={}", b.profile.path().display())])
        .collect::<Vec<_>>();
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": CHROMIUM, "args": args}
        }}});
        let v = b.call("POST", "/session", Some(caps));
        b.session = v["sessionId"].as_str().expect("a session id").to_string();
        b
    }

    fn try_call(&self, method: &str, path: &str, body: Option<Value>) -> Option<Value> {
        let body = body.map(|b| b.to_string()).unwrap_or_default();
        let headers = [("Content-Type", "application/json")];
        let mut s = TcpStream::connect(("127.0.0.1", self.port)).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(60))).ok()?;
        let head = format!(
            "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nConnection: close\r\nContent-Length: {}\r\n{}: {}\r\n\r\n",
            self.port,
            body.len(),
            headers[0].0,
            headers[0].1
        );
        s.write_all(head.as_bytes()).ok()?;
        s.write_all(body.as_bytes()).ok()?;
        // chromedriver keeps the connection open: read the head, then Content-Length bytes.
        let mut out = Vec::new();
        let mut chunk = [0u8; 8192];
        let end = loop {
            if let Some(i) = out.windows(4).position(|w| w == b"\r\n\r\n") {
                break i;
            }
            let n = s.read(&mut chunk).ok().filter(|&n| n > 0)?;
            out.extend_from_slice(&chunk[..n]);
        };
        let head = String::from_utf8_lossy(&out[..end]).to_ascii_lowercase();
        let len: usize = head
            .lines()
            .find_map(|l| l.strip_prefix("content-length:"))
            .and_then(|v| v.trim().parse().ok())?;
        while out.len() < end + 4 + len {
            let n = s.read(&mut chunk).ok().filter(|&n| n > 0)?;
            out.extend_from_slice(&chunk[..n]);
        }
        let v: Value = serde_json::from_slice(&out[end + 4..end + 4 + len]).ok()?;
        Some(v["value"].clone())
    }

    /// A WebDriver command; panics with the driver's error.
    pub fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let v = self
            .try_call(method, path, body)
            .unwrap_or_else(|| panic!("chromedriver did not answer {method} {path}"));
        if let Some(e) = v.get("error") {
            panic!("{method} {path}: {e}: {}", v["message"]);
        }
        v
    }

    pub fn session_call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        self.call(method, &format!("/session/{}{path}", self.session), body)
    }

    pub fn goto(&self, url: &str) {
        self.session_call("POST", "/url", Some(json!({"url": url})));
    }

    /// Runs `script` (a function body) in the page; its return value.
    pub fn eval(&self, script: &str) -> Value {
        self.session_call(
            "POST",
            "/execute/sync",
            Some(json!({"script": script, "args": []})),
        )
    }

    /// The WebDriver id of the element `css` selects.
    pub fn element(&self, css: &str) -> String {
        let v = self.session_call(
            "POST",
            "/element",
            Some(json!({"using": "css selector", "value": css})),
        );
        v.as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .expect("an element id")
            .to_string()
    }

    pub fn click(&self, css: &str) {
        let id = self.element(css);
        self.session_call("POST", &format!("/element/{id}/click"), Some(json!({})));
    }

    /// Draws each stroke with a mouse pointer: points are offsets from the element's centre.
    pub fn draw(&self, css: &str, strokes: &[Vec<[i64; 2]>]) {
        let id = self.element(css);
        let origin = json!({"element-6066-11e4-a52e-4f735466cecf": id});
        let mut actions = Vec::new();
        for stroke in strokes {
            for (i, p) in stroke.iter().enumerate() {
                let duration = if i == 0 { 0 } else { 8 };
                actions.push(json!({"type": "pointerMove", "duration": duration,
                                    "origin": origin, "x": p[0], "y": p[1]}));
                if i == 0 {
                    actions.push(json!({"type": "pointerDown", "button": 0}));
                }
            }
            actions.push(json!({"type": "pointerUp", "button": 0}));
        }
        let body = json!({"actions": [{"type": "pointer", "id": "mouse",
                           "parameters": {"pointerType": "mouse"}, "actions": actions}]});
        self.session_call("POST", "/actions", Some(body));
    }

    /// A PNG screenshot of the window.
    pub fn screenshot(&self) -> Vec<u8> {
        use base64::Engine;
        let v = self.session_call("GET", "/screenshot", None);
        base64::engine::general_purpose::STANDARD
            .decode(v.as_str().expect("base64 text"))
            .expect("valid base64")
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = self.try_call("DELETE", &format!("/session/{}", self.session), None);
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}
