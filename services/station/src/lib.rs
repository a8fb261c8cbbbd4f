//! The station service: the operator's web page and the Foxglove live view, as one node of the
//! graph (`sketchgrasp station` launches it with the rest).
//!
//! It subscribes to `camera/frame`, `grasp/detections`, `grasp/outcome` and `sketch/query`, and
//! publishes `sketch/query` when someone sends a drawing. Three parts:
//!
//! - the service loop (this thread, the WaitSet): copies what arrives into [`state::State`]
//!   under a mutex and bumps a version on a `tokio::sync::watch` channel; it never waits on the
//!   web side, so no client can slow the graph (outcomes are a no-drop service: a stalled
//!   subscriber would stall the executor);
//! - a publisher thread with its own iceoryx2 node and WaitSet loop, which sends each accepted
//!   sketch as the next query within [`PUBLISH_TICK_MS`] (a WaitSet cannot wait on a channel,
//!   so it looks on a short tick) and, like every service, re-delivers the current query to a
//!   stage that restarts;
//! - a tokio runtime with the web server ([`http`]) and the Foxglove server ([`fox`]).
//!
//! The token is random per run (or read from `--token-file`, which `sketchgrasp station` writes
//! with mode 0600, so it never appears in a process list). With a generated token the URL is
//! logged as `station: http://HOST:PORT/?token=TOKEN`; with a token file only
//! `station listening on http://HOST:PORT/`.

use std::net::IpAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

use anyhow::{bail, Context};
use sketchgrasp_ipc_types::{
    names, split_frame, GraspDetections, GraspOutcome, Header, SketchQuery, Stage,
};
use sketchgrasp_service_runtime::{log, now_ns, CommonArgs, Flow, Runtime, StampExt, Wake};
use tokio::sync::watch;

mod draw;
pub mod fox;
pub mod http;
pub mod sketch_input;
pub mod state;

use state::{Frame, Outcome, Query, State};

const NAME: &str = "station";
/// How often the publisher looks for posted sketches (the most a send waits).
const PUBLISH_TICK_MS: u64 = 10;

/// The operator's page and the Foxglove live view; posts sketch/query
#[derive(clap::Parser, Clone, Debug)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Port of the page and its API (0: any free port; the log line names it).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Address to listen on; anything but a loopback address is reachable from other machines.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: IpAddr,
    /// Port of the Foxglove WebSocket server (0: none).
    #[arg(long, default_value_t = 8765)]
    pub foxglove_port: u16,
    /// Read the token from this file instead of making one.
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
}

/// 128 random bits from the kernel, as hex.
pub fn random_token() -> anyhow::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom for the token")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

fn read_token(path: &std::path::Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the token file {}", path.display()))?;
    let token = text.trim().to_string();
    let ok = token.len() >= 16 && token.bytes().all(|b| b.is_ascii_alphanumeric());
    if !ok {
        bail!(
            "the token file {} must hold at least 16 letters or digits",
            path.display()
        );
    }
    Ok(token)
}

/// The host part of the printed URL: loopback for a wildcard bind (what this machine's browser
/// reaches), otherwise the address itself.
fn url_host(bind: IpAddr) -> String {
    match bind {
        IpAddr::V4(a) if a.is_unspecified() => "127.0.0.1".into(),
        IpAddr::V6(a) if a.is_unspecified() => "127.0.0.1".into(),
        IpAddr::V4(a) => a.to_string(),
        IpAddr::V6(a) => format!("[{a}]"),
    }
}

/// Publishes each accepted sketch as the next query, on its own iceoryx2 node.
fn publisher(
    prefix: String,
    node: String,
    submits: mpsc::Receiver<http::Submit>,
    state: Arc<Mutex<State>>,
    version: Arc<watch::Sender<u64>>,
    ready: mpsc::Sender<anyhow::Result<()>>,
) {
    let opened = Runtime::new(&prefix, &node).and_then(|rt| {
        let out = rt.output::<SketchQuery>(names::SKETCH_QUERY)?;
        Ok((rt, out))
    });
    let (rt, out) = match opened {
        Ok(x) => {
            let _ = ready.send(Ok(()));
            x
        }
        Err(e) => {
            let _ = ready.send(Err(e.into()));
            return;
        }
    };
    // A WaitSet loop (not a blocking recv), so that the runtime re-delivers the current query
    // to a stage that restarts; the channel is looked at on a short tick.
    let publish = |s: http::Submit| {
        let q = *s.query;
        let sent = (|| -> anyhow::Result<u64> {
            let mut sample = out.publisher.loan_uninit()?;
            let h: &mut Header = sample.user_header_mut();
            *h = Header {
                query_id: q.query_id,
                category: q.category,
                ..Header::default()
            };
            h.mark_stage(Stage::SketchSource, now_ns());
            let sent_ns = h.stamp(Stage::SketchSource).published_ns;
            sample.write_payload(q).send()?;
            out.notify()?;
            Ok(sent_ns)
        })();
        match sent {
            Ok(sent_ns) => {
                log!(
                    NAME,
                    "query {}: {} stroke(s), {} point(s){} from the page",
                    q.query_id,
                    q.stroke_count,
                    q.point_count,
                    if s.category.is_empty() {
                        String::new()
                    } else {
                        format!(" ({:?})", s.category)
                    }
                );
                let mut st = state.lock().unwrap_or_else(|p| p.into_inner());
                st.on_query(Query {
                    id: q.query_id,
                    category: s.category,
                    strokes: s.strokes,
                    sent_ns,
                    first_grasp_ms: None,
                });
                version.send_replace(st.version);
                drop(st);
                let _ = s.done.send(Ok(()));
            }
            Err(e) => {
                log!(NAME, "publishing query {} failed: {e:#}", q.query_id);
                let _ = s.done.send(Err(format!("{e:#}")));
            }
        }
    };
    let tick = Duration::from_millis(PUBLISH_TICK_MS);
    let _ = rt.run(&[], Some(tick), |_| loop {
        match submits.try_recv() {
            Ok(s) => publish(s),
            Err(mpsc::TryRecvError::Empty) => return Flow::Continue,
            Err(mpsc::TryRecvError::Disconnected) => return Flow::Stop,
        }
    });
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let token = match &args.token_file {
        Some(p) => read_token(p)?,
        None => random_token()?,
    };
    let node = args.common.node_name(NAME).to_string();
    let rt = Runtime::new(&args.common.prefix, &node)?;
    let frames = rt.slice_input::<u8>(names::CAMERA_FRAME)?;
    let detections = rt.input::<GraspDetections>(names::GRASP_DETECTIONS)?;
    let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME)?;
    let queries = rt.input::<SketchQuery>(names::SKETCH_QUERY)?;

    let state = Arc::new(Mutex::new(State::default()));
    let (version_tx, version_rx) = watch::channel(0u64);
    let version = Arc::new(version_tx);
    let last_query_id = Arc::new(AtomicU64::new(0));

    let (submit_tx, submit_rx) = mpsc::channel();
    let (ready_tx, ready_rx) = mpsc::channel();
    let publisher = {
        let (prefix, node) = (args.common.prefix.clone(), format!("{node}-sketch"));
        let (state, version) = (state.clone(), version.clone());
        std::thread::spawn(move || publisher(prefix, node, submit_rx, state, version, ready_tx))
    };
    ready_rx
        .recv()
        .map_err(|_| anyhow::anyhow!("the publisher thread ended before opening its port"))??;

    let web = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("station-web")
        .enable_all()
        .build()
        .context("starting the web server's runtime")?;
    let listener = web
        .block_on(tokio::net::TcpListener::bind((args.bind, args.port)))
        .with_context(|| {
            format!(
                "cannot listen on {}:{} (another station? pass --port)",
                args.bind, args.port
            )
        })?;
    let port = listener.local_addr()?.port();
    let fox = match args.foxglove_port {
        0 => None,
        p => Some(Arc::new(
            web.block_on(fox::Fox::start(&args.bind.to_string(), p))?,
        )),
    };
    let ctx = Arc::new(http::Ctx::new(
        token.clone(),
        state.clone(),
        version_rx.clone(),
        submit_tx,
        last_query_id.clone(),
    ));
    let (stop_tx, stop_rx) = watch::channel(false);
    web.spawn(http::serve(listener, ctx, stop_rx));
    if let Some(fox) = fox.clone() {
        // Views go to Foxglove from here, so that JPEG encoding never runs on the service loop.
        let (state, mut changed) = (state.clone(), version_rx.clone());
        web.spawn(async move {
            let mut last: Option<Arc<state::View>> = None;
            while changed.changed().await.is_ok() {
                let view = state.lock().unwrap_or_else(|p| p.into_inner()).view.clone();
                if let Some(v) = view {
                    if !last.as_ref().is_some_and(|l| Arc::ptr_eq(l, &v)) {
                        fox.log_view(&v);
                        last = Some(v);
                    }
                }
            }
        });
    }

    let host = url_host(args.bind);
    if !args.bind.is_loopback() {
        log!(
            NAME,
            "warning: listening on {}, reachable from other machines; anyone with the token can steer the robot",
            args.bind
        );
    }
    match &args.token_file {
        Some(_) => log!(NAME, "station listening on http://{host}:{port}/"),
        None => log!(NAME, "station: http://{host}:{port}/?token={token}"),
    }
    if let Some(f) = &fox {
        log!(NAME, "foxglove: ws://{host}:{}", f.port);
    }
    log!(NAME, "station ready");

    let lock = || state.lock().unwrap_or_else(|p| p.into_inner());
    let exit = rt.run(
        &[
            frames.wait(),
            detections.wait(),
            outcomes.wait(),
            queries.wait(),
        ],
        None,
        |wake| {
            let Wake::Input(i) = wake else {
                return Flow::Continue;
            };
            let before = lock().version;
            match i {
                0 => loop {
                    match frames.subscriber.receive() {
                        Ok(Some(s)) => {
                            let h = *s.user_header();
                            let (w, hgt) = (h.frame.width, h.frame.height);
                            match split_frame(s.payload(), w as usize, hgt as usize) {
                                Ok((rgb, _)) => {
                                    let frame = Frame {
                                        header: h,
                                        width: w,
                                        height: hgt,
                                        rgb: rgb.to_vec(),
                                    };
                                    drop(s);
                                    lock().on_frame(frame, now_ns());
                                }
                                Err(e) => log!(NAME, "frame {}: {e}", h.seq),
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            log!(NAME, "receiving a frame failed: {e:?}");
                            break;
                        }
                    }
                },
                1 => loop {
                    match detections.subscriber.receive() {
                        Ok(Some(s)) => {
                            let h = *s.user_header();
                            lock().on_detections(&h, s.payload().as_slice(), now_ns());
                        }
                        Ok(None) => break,
                        Err(e) => {
                            log!(NAME, "receiving detections failed: {e:?}");
                            break;
                        }
                    }
                },
                2 => loop {
                    match outcomes.subscriber.receive() {
                        Ok(Some(s)) => {
                            let (h, o) = (*s.user_header(), *s.payload());
                            drop(s);
                            let outcome = Outcome {
                                seq: h.seq,
                                query_id: h.query_id,
                                status: o.status,
                                grasped_category: o.grasped_category.as_str().to_string(),
                            };
                            let mut st = lock();
                            st.on_outcome(&h, outcome);
                            let (n, lat) = (st.outcomes_seen, st.latency_ms());
                            drop(st);
                            if let Some(f) = &fox {
                                f.log_outcome(&h, &o);
                                f.log_latency(n, &lat);
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            log!(NAME, "receiving an outcome failed: {e:?}");
                            break;
                        }
                    }
                },
                _ => loop {
                    match queries.subscriber.receive() {
                        Ok(Some(s)) => {
                            let (h, q) = (*s.user_header(), s.payload());
                            last_query_id.fetch_max(q.query_id, Ordering::SeqCst);
                            match q.strokes() {
                                Ok(strokes) => {
                                    let query = Query {
                                        id: q.query_id,
                                        category: q.category.as_str().to_string(),
                                        strokes: strokes.iter().map(|s| s.to_vec()).collect(),
                                        ..Query::default()
                                    };
                                    lock().on_query(query);
                                    if let Some(f) = &fox {
                                        f.log_query(&h, q);
                                    }
                                }
                                Err(e) => log!(NAME, "query {}: {e}", q.query_id),
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            log!(NAME, "receiving a query failed: {e:?}");
                            break;
                        }
                    }
                },
            }
            let after = lock().version;
            if after != before {
                version.send_replace(after);
            }
            Flow::Continue
        },
    );
    // Stop the servers first (their tasks hold the submit channel), then the publisher.
    let _ = stop_tx.send(true);
    if let Some(f) = &fox {
        web.block_on(f.stop());
    }
    web.shutdown_timeout(Duration::from_secs(2));
    let _ = publisher.join();
    exit?;
    log!(NAME, "stopped");
    Ok(())
}
