//! Two bridges on this machine, each on its own iceoryx2 prefix (two hosts' shared memory),
//! joined by Zenoh on localhost: an `image/features` sample published on host a's prefix comes
//! out on host b's through the link tunnel, whole, with its header, and the subscriber on b is
//! never woken before its sample is there. A topic that does not cross stays on its host. No root
//! needed (`tests/tests/two_hosts.rs` runs the whole graph across network namespaces).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::service::messaging_pattern::MessagingPattern;
use sketchgrasp_ipc_types::{names, GraspOutcome, Stage};
use sketchgrasp_service_runtime::{config_for_prefix, now_ns, remove_run_leftovers, Runtime};

const BRIDGE: &str = env!("CARGO_BIN_EXE_sketchgrasp-bridge");
/// Fc at 640×480: 40 × 30 cells × 128 channels × 2 views.
const FLOATS: usize = 40 * 30 * 128 * 2;
const SAMPLES: u32 = 30;

struct Bridge(Child);

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-INT", &self.0.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free localhost port")
}

/// Starts a bridge and sends each of its log lines to `lines`.
fn bridge(args: &[String], lines: mpsc::Sender<String>) -> Bridge {
    let mut child = Command::new(BRIDGE)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the bridge");
    let err = child.stderr.take().expect("piped");
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            eprintln!("{line}");
            let _ = lines.send(line);
        }
    });
    Bridge(child)
}

fn wait_for(lines: &mpsc::Receiver<String>, what: &str, ready: &mut usize) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while *ready < 2 {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = lines
            .recv_timeout(left)
            .unwrap_or_else(|_| panic!("no {what:?} from both bridges in 30 s"));
        if line.contains(what) {
            *ready += 1;
        }
    }
}

#[test]
fn a_sample_crosses_whole_with_its_header_and_never_after_its_wake() {
    let dir = tempfile::tempdir().unwrap();
    let token = dir.path().join("link.token");
    std::fs::write(&token, "a-test-token-of-24-chars\n").unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let tag = std::process::id();
    let (prefix_a, prefix_b) = (format!("sgta{tag}_"), format!("sgtb{tag}_"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let common = |prefix: &str, host: &str, peer: &str| -> Vec<String> {
        [
            "--prefix",
            prefix,
            "--graph",
            "tunnel-test",
            "--host",
            host,
            "--peer",
            peer,
            "--token-file",
            token.to_str().unwrap(),
        ]
        .map(String::from)
        .to_vec()
    };
    let mut args_a = common(&prefix_a, "a", "b");
    args_a.extend(["--listen", &endpoint, "--out", names::IMAGE_FEATURES].map(String::from));
    let mut args_b = common(&prefix_b, "b", "a");
    let inbound = format!("{}@a", names::IMAGE_FEATURES);
    args_b.extend(["--connect", &endpoint, "--in", &inbound].map(String::from));

    let (tx, lines) = mpsc::channel();
    let _a = bridge(&args_a, tx.clone());
    let _b = bridge(&args_b, tx);
    let mut ready = 0;
    wait_for(&lines, "bridge ready", &mut ready);

    let rt_a = Runtime::new(&prefix_a, "test-a").unwrap();
    let rt_b = Runtime::new(&prefix_b, "test-b").unwrap();
    let out = rt_a
        .slice_output::<f32>(names::IMAGE_FEATURES, FLOATS)
        .unwrap();
    let input = rt_b.slice_input::<f32>(names::IMAGE_FEATURES).unwrap();
    // Stays on host a: no bridge carries it.
    let local_only = rt_a.output::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();

    let mut empty_wakes = 0;
    for i in 0..SAMPLES {
        let mut s = out.publisher.loan_slice_uninit(FLOATS).unwrap();
        let sent_at = now_ns();
        s.user_header_mut().seq = u64::from(i);
        s.user_header_mut()
            .stamp_mut(Stage::ImageEncoder)
            .published_ns = sent_at;
        let s = s.write_from_fn(|k| (k as u32 ^ i) as f32);
        s.send().unwrap();
        out.notify().unwrap();
        local_only
            .publisher
            .send_copy(GraspOutcome::default())
            .unwrap();

        // Woken, the sample must be there: the bridge publishes before it notifies.
        let deadline = Instant::now() + Duration::from_secs(10);
        let got = loop {
            let left = deadline.saturating_duration_since(Instant::now());
            assert!(!left.is_zero(), "sample {i} did not cross in 10 s");
            let woke = input.listener.timed_wait(|_| {}, left).unwrap();
            if woke == 0 {
                continue;
            }
            match input.subscriber.receive().unwrap() {
                Some(s) => break s,
                None => empty_wakes += 1,
            }
        };
        assert_eq!(got.user_header().seq, u64::from(i));
        assert_eq!(got.payload().len(), FLOATS, "sample {i}'s length");
        let wrong = (0..FLOATS).find(|&k| got.payload()[k] != (k as u32 ^ i) as f32);
        assert_eq!(wrong, None, "sample {i}: first wrong element");
        // One machine, one clock: the measured offset is about zero, so the restamped time
        // stays within a millisecond of what was sent.
        let stamped = got.user_header().stamp(Stage::ImageEncoder).published_ns;
        assert!(
            stamped.abs_diff(sent_at) < 1_000_000,
            "sample {i}: stamp moved by {} ns",
            stamped as i128 - sent_at as i128
        );
    }
    assert_eq!(empty_wakes, 0, "wakes that found no sample");

    // The topic that stays on host a has no service on host b; the crossing one's link
    // service is there.
    let config_b = config_for_prefix(&prefix_b).unwrap();
    let exists_on_b = |name: &str| {
        ipc::Service::does_exist(
            &ServiceName::new(name).unwrap(),
            &config_b,
            MessagingPattern::PublishSubscribe,
        )
        .unwrap()
    };
    assert!(exists_on_b(&format!("link/{}", names::IMAGE_FEATURES)));
    assert!(
        !exists_on_b(names::GRASP_OUTCOME),
        "grasp/outcome reached host b's shared memory"
    );

    drop((input, out, local_only, rt_a, rt_b));
    drop(_a);
    drop(_b);
    let _ = remove_run_leftovers(&prefix_a);
    let _ = remove_run_leftovers(&prefix_b);
}
