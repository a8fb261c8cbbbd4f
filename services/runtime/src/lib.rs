//! The runtime every sketchgrasp service runs on: one iceoryx2 node per process under a per-run
//! prefix, pub/sub ports sized from `sketchgrasp-ipc-types` and each paired with an event service
//! of the same name, a WaitSet loop that wakes on those events (never a polling sleep), header
//! stamping on one machine-wide monotonic clock, and a clean exit on SIGINT and SIGTERM.
//!
//! A service's `main` is: parse flags → [`Runtime::new`] → open [`Input`]s and [`Output`]s →
//! [`Runtime::run`] with a callback that receives, computes into a loaned sample, stamps, sends
//! and notifies. The callback must not panic on bad input: it logs with [`log`] and returns
//! [`Flow::Continue`].
//!
//! ```no_run
//! use sketchgrasp_service_runtime::{Runtime, Wake, Flow};
//! use sketchgrasp_ipc_types::{names, GraspOutcome};
//! let rt = Runtime::new("sg_demo_", "printer").unwrap();
//! let outcomes = rt.input::<GraspOutcome>(names::GRASP_OUTCOME).unwrap();
//! rt.run(&[outcomes.wait()], None, |wake| {
//!     if let Wake::Input(0) = wake {
//!         while let Ok(Some(s)) = outcomes.subscriber.receive() {
//!             println!("frame {}: status {}", s.user_header().seq, s.payload().status);
//!         }
//!     }
//!     Flow::Continue
//! })
//! .unwrap();
//! ```

use std::cell::RefCell;
use std::fmt::Debug;
use std::rc::{Rc, Weak};
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use sketchgrasp_ipc_types::{self as types, Header};

pub mod args;
mod leftovers;
mod ports;

pub use args::{service_main, CommonArgs, ModelArgs, ModelLoadError, NetworkArgs};
pub use iceoryx2;
pub use leftovers::{
    mapping_of, remove_run_leftovers, remove_run_leftovers_if_unused, run_leftovers,
};
pub use ports::{Input, Output};
pub use sketchgrasp_ipc_types;

/// Every payload is aligned to this, so that tensors and the frame's u16 depth plane can be
/// viewed in place.
pub const PAYLOAD_ALIGNMENT: usize = 64;

/// Something the runtime could not set up; names the service or the value that was wrong.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("invalid iceoryx2 prefix {0:?}: use letters, digits, '_' or '-'")]
    BadPrefix(String),
    #[error("invalid node name {0:?}")]
    BadNodeName(String),
    #[error("invalid service name {0:?}")]
    BadServiceName(String),
    #[error("service {0:?} is not part of the pipeline contract")]
    UnknownService(String),
    #[error("cannot create the iceoryx2 node {node:?}: {detail}")]
    Node { node: String, detail: String },
    #[error("cannot open service {service:?}: {detail}")]
    Service { service: String, detail: String },
    #[error("cannot create a {port} on {service:?}: {detail}")]
    Port {
        service: String,
        port: &'static str,
        detail: String,
    },
    #[error("the WaitSet failed: {0}")]
    WaitSet(String),
    #[error("{what} on {service:?} failed: {detail}")]
    Io {
        service: String,
        what: &'static str,
        detail: String,
    },
}

/// CLOCK_MONOTONIC in nanoseconds: one clock for every process on the machine, so stamps taken
/// in different services subtract meaningfully.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Wall-clock nanoseconds since the Unix epoch (capture times in recordings).
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// A log line on stderr, tagged with the service; bad messages are logged, never fatal.
#[macro_export]
macro_rules! log {
    ($service:expr, $($arg:tt)*) => {
        eprintln!("[{}] {}", $service, format_args!($($arg)*))
    };
}

/// One process's node on the run's prefix.
pub struct Runtime {
    node: Node<ipc::Service>,
    name: String,
    /// [`types::GRAPH_READY`]: `None` when the run already has its maximum of nodes on it (the
    /// service then works without ready events).
    ready: Option<Ready>,
    /// This process's outputs, re-announced to new subscribers when a peer becomes ready.
    outputs: RefCell<Vec<Registered>>,
}

/// An output as the runtime keeps it: weak, so that dropping the output drops its ports.
type Registered = (Weak<dyn UpdateConnections>, Weak<Notifier<ipc::Service>>);

struct Ready {
    listener: Listener<ipc::Service>,
    /// Created by [`Runtime::announce_ready`]; only stages announce.
    notifier: RefCell<Option<Notifier<ipc::Service>>>,
    factory: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

fn open_ready(node: &Node<ipc::Service>) -> Result<Ready, String> {
    let name = ServiceName::new(types::GRAPH_READY).map_err(|e| format!("{e:?}"))?;
    let factory = node
        .service_builder(&name)
        .event()
        .max_notifiers(types::GRAPH_MAX_NODES)
        .max_listeners(types::GRAPH_MAX_NODES)
        .event_id_max_value(types::EVENT_ID_MAX)
        .notifier_dead_event(EventId::new(types::EVENT_PEER_DEAD))
        .open_or_create()
        .map_err(|e| format!("{e:?}"))?;
    let listener = factory
        .listener_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    Ok(Ready {
        listener,
        notifier: RefCell::new(None),
        factory,
    })
}

/// The iceoryx2 config for a run prefix: every file the run creates starts with it, so parallel
/// runs and tests never see each other.
pub fn config_for_prefix(prefix: &str) -> Result<Config, RuntimeError> {
    let ok = !prefix.is_empty()
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if !ok {
        return Err(RuntimeError::BadPrefix(prefix.to_string()));
    }
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| RuntimeError::BadPrefix(prefix.into()))?;
    Ok(config)
}

/// A listener the loop waits on, with an optional deadline.
pub struct Attach<'a> {
    pub listener: &'a Listener<ipc::Service>,
    pub deadline: Option<Duration>,
}

/// Why the loop woke the callback.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    /// Input `i` (index into the attachments) has events: drain its subscriber.
    Input(usize),
    /// A publisher of input `i` died (its process is gone); dead nodes were cleaned.
    PeerDied(usize),
    /// Input `i` saw nothing for its deadline.
    Deadline(usize),
    /// The loop's interval elapsed.
    Tick,
    /// A stage of the run announced that it is ready (it started or restarted); this process's
    /// outputs have already re-delivered their history to it.
    PeerReady,
}

/// What the callback wants next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

/// Why [`Runtime::run`] returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    /// SIGINT or SIGTERM.
    Signal,
    /// The callback returned [`Flow::Stop`].
    Stopped,
}

impl Runtime {
    /// Creates this process's node under `prefix` and removes what dead nodes of the same
    /// prefix left behind (a killed predecessor's ports would otherwise hold service slots).
    pub fn new(prefix: &str, node_name: &str) -> Result<Self, RuntimeError> {
        let config = config_for_prefix(prefix)?;
        let name =
            NodeName::new(node_name).map_err(|_| RuntimeError::BadNodeName(node_name.into()))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| RuntimeError::Node {
                node: node_name.to_string(),
                detail: format!("{e:?}"),
            })?;
        let cleaned = node.try_cleanup_dead_nodes();
        if cleaned.cleanups > 0 {
            log!(
                node_name,
                "removed {} dead node(s) of this run",
                cleaned.cleanups
            );
        }
        let ready = match open_ready(&node) {
            Ok(r) => Some(r),
            Err(e) => {
                log!(node_name, "no ready events ({}): {e}", types::GRAPH_READY);
                None
            }
        };
        Ok(Self {
            node,
            name: node_name.to_string(),
            ready,
            outputs: RefCell::new(Vec::new()),
        })
    }

    /// Tells the run's other nodes that this stage is ready (call once its ports exist, before
    /// [`Runtime::run`]): each re-delivers its outputs' history to the new subscribers, and the
    /// lock-step sketch source re-triggers a frame that a crash lost.
    pub fn announce_ready(&self) {
        let Some(ready) = &self.ready else { return };
        let mut slot = ready.notifier.borrow_mut();
        if slot.is_none() {
            match ready.factory.notifier_builder().create() {
                Ok(n) => *slot = Some(n),
                Err(e) => {
                    log!(self.name, "cannot announce readiness: {e:?}");
                    return;
                }
            }
        }
        if let Some(n) = slot.as_ref() {
            if let Err(e) = n.notify_with_custom_event_id(EventId::new(types::EVENT_SAMPLE)) {
                log!(self.name, "cannot announce readiness: {e:?}");
            }
        }
        // Our own announcement is not news to us.
        let _ = ready.listener.try_wait(|_| {});
    }

    /// Re-delivers every output's history to subscribers that appeared since its last send, and
    /// wakes them.
    fn redeliver(&self) {
        self.outputs.borrow_mut().retain(|(publisher, notifier)| {
            let (Some(p), Some(n)) = (publisher.upgrade(), notifier.upgrade()) else {
                return false;
            };
            if p.update_connections().is_ok() {
                let _ = n.notify_with_custom_event_id(EventId::new(types::EVENT_SAMPLE));
            }
            true
        });
    }

    fn register<P: Debug + IceoryxSend + ?Sized + 'static>(&self, out: &Output<P>) {
        let publisher: Rc<dyn UpdateConnections> = out.publisher.clone();
        self.outputs
            .borrow_mut()
            .push((Rc::downgrade(&publisher), Rc::downgrade(&out.notifier)));
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Waits on the attachments (and an optional interval) and calls `on_wake` for each event,
    /// until the callback says stop or SIGINT/SIGTERM arrives. Each listener is drained before
    /// its callback runs, so a callback only has to drain its subscriber.
    pub fn run<F: FnMut(Wake) -> Flow>(
        &self,
        attachments: &[Attach<'_>],
        interval: Option<Duration>,
        mut on_wake: F,
    ) -> Result<Exit, RuntimeError> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?;
        let mut guards = Vec::with_capacity(attachments.len());
        for a in attachments {
            let guard = match a.deadline {
                Some(d) => waitset.attach_deadline(a.listener, d),
                None => waitset.attach_notification(a.listener),
            }
            .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?;
            guards.push(guard);
        }
        let tick = match interval {
            Some(d) => Some(
                waitset
                    .attach_interval(d)
                    .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?,
            ),
            None => None,
        };
        let ready_guard = match &self.ready {
            Some(r) => Some(
                waitset
                    .attach_notification(&r.listener)
                    .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?,
            ),
            None => None,
        };
        let mut process = |id: WaitSetAttachmentId<ipc::Service>| {
            let mut flow = Flow::Continue;
            if let (Some(g), Some(r)) = (&ready_guard, &self.ready) {
                if id.has_event_from(g) {
                    let (mut announced, mut died) = (false, false);
                    let _ = r.listener.try_wait(|e| match e.id.as_value() {
                        types::EVENT_PEER_DEAD => died = true,
                        _ => announced = true,
                    });
                    if died {
                        self.node.try_cleanup_dead_nodes();
                    }
                    if announced {
                        self.redeliver();
                        flow = on_wake(Wake::PeerReady);
                    }
                }
            }
            if let Some(t) = &tick {
                if flow == Flow::Continue && id.has_event_from(t) {
                    flow = on_wake(Wake::Tick);
                }
            }
            for (i, guard) in guards.iter().enumerate() {
                if flow == Flow::Stop {
                    break;
                }
                if id.has_event_from(guard) {
                    let mut died = false;
                    // A failed try_wait leaves the events queued; the next wake-up drains them.
                    let _ = attachments[i].listener.try_wait(|e| {
                        died |= e.id.as_value() == types::EVENT_PEER_DEAD;
                    });
                    if died {
                        self.node.try_cleanup_dead_nodes();
                        flow = on_wake(Wake::PeerDied(i));
                    }
                    if flow == Flow::Continue {
                        flow = on_wake(Wake::Input(i));
                    }
                } else if id.has_missed_deadline(guard) {
                    flow = on_wake(Wake::Deadline(i));
                }
            }
            if flow == Flow::Stop {
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        };
        loop {
            match waitset.wait_and_process(&mut process) {
                Ok(WaitSetRunResult::TerminationRequest) => return Ok(Exit::Signal),
                // Another signal interrupted the wait (SIGCONT after SIGSTOP, a child's SIGCHLD):
                // not a request to stop. SIGINT/SIGTERM are seen by the next call, which checks
                // for them first and returns TerminationRequest.
                Ok(WaitSetRunResult::Interrupt) => {}
                Ok(_) => return Ok(Exit::Stopped),
                Err(e) => return Err(RuntimeError::WaitSet(format!("{e:?}"))),
            }
        }
    }
}

/// Stamp helpers for the three boundaries of one stage.
pub trait StampExt {
    fn mark_received(&mut self, stage: types::Stage, t_ns: u64);
    fn mark_computed(&mut self, stage: types::Stage);
    fn mark_published(&mut self, stage: types::Stage);
    /// All three for a stage that publishes as soon as it has computed: received at `t_ns`,
    /// computed, then published, in that order.
    fn mark_stage(&mut self, stage: types::Stage, t_ns: u64) {
        self.mark_received(stage, t_ns);
        self.mark_computed(stage);
        self.mark_published(stage);
    }
}

impl StampExt for Header {
    fn mark_received(&mut self, stage: types::Stage, t_ns: u64) {
        self.stamp_mut(stage).received_ns = t_ns;
    }
    fn mark_computed(&mut self, stage: types::Stage) {
        self.stamp_mut(stage).computed_ns = now_ns();
    }
    /// Taken immediately before the stage's first `send()`: the header cannot change after it
    /// (a later message of the same stage, such as the executor's outcome, carries it as is).
    fn mark_published(&mut self, stage: types::Stage) {
        self.stamp_mut(stage).published_ns = now_ns();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_ipc_types::{names, GraspOutcome, Stage};
    use std::sync::atomic::{AtomicU32, Ordering};

    fn unique_prefix(tag: &str) -> String {
        static N: AtomicU32 = AtomicU32::new(0);
        format!(
            "sgrt_{tag}_{}_{}_",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        )
    }

    #[test]
    fn bad_prefix_and_unknown_service_are_named() {
        assert!(matches!(
            Runtime::new("has/slash", "n"),
            Err(RuntimeError::BadPrefix(p)) if p == "has/slash"
        ));
        let prefix = unique_prefix("bad");
        let rt = Runtime::new(&prefix, "n").unwrap();
        let err = rt.output::<GraspOutcome>("not/ours").err().unwrap();
        assert!(err.to_string().contains("not/ours"), "{err}");
        drop(rt);
        remove_run_leftovers(&prefix).unwrap();
    }

    #[test]
    fn a_slice_sample_is_read_in_place_from_shared_memory() {
        let prefix = unique_prefix("inplace");
        let rt = Runtime::new(&prefix, "test").unwrap();
        let out = rt.slice_output::<f32>(names::IMAGE_FEATURES, 1024).unwrap();
        let inp = rt.slice_input::<f32>(names::IMAGE_FEATURES).unwrap();
        let sample = out.publisher.loan_slice_uninit(1000).unwrap();
        let mut sample = sample.write_from_fn(|i| i as f32);
        sample.user_header_mut().seq = 9;
        sample.user_header_mut().mark_published(Stage::ImageEncoder);
        sample.send().unwrap();
        out.notify().unwrap();
        // The event arrives before we wait: a waitset callback must see input 0 at once.
        let mut seen = Vec::new();
        let exit = rt
            .run(&[inp.wait()], None, |wake| {
                if let Wake::Input(0) = wake {
                    while let Some(s) = inp.subscriber.receive().unwrap() {
                        let where_ = mapping_of(s.payload().as_ptr() as *const u8);
                        seen.push((s.user_header().seq, s.payload()[999], where_));
                    }
                }
                if seen.is_empty() {
                    Flow::Continue
                } else {
                    Flow::Stop
                }
            })
            .unwrap();
        assert_eq!(exit, Exit::Stopped);
        let (seq, last, mapping) = &seen[0];
        assert_eq!((*seq, *last), (9, 999.0));
        let mapping = mapping.as_deref().expect("payload sits in a file mapping");
        assert!(
            mapping.starts_with("/dev/shm/") && mapping.contains(&prefix),
            "payload is mapped from {mapping}"
        );
        // A heap copy would not be in shared memory.
        let copy: Vec<f32> = vec![1.0; 1000];
        assert!(mapping_of(copy.as_ptr() as *const u8).is_none());
        drop((out, inp, rt));
        remove_run_leftovers(&prefix).unwrap();
        assert_eq!(run_leftovers(&prefix), Vec::<std::path::PathBuf>::new());
    }

    /// A subscriber allowed one borrowed sample, with several samples waiting (what a
    /// restarted sketch encoder finds: the history sample and newer queries).
    #[test]
    fn receive_newest_drains_more_samples_than_may_be_borrowed() {
        use sketchgrasp_ipc_types::SketchQuery;
        let prefix = unique_prefix("newest");
        let rt = Runtime::new(&prefix, "test").unwrap();
        let out = rt.output::<SketchQuery>(names::SKETCH_QUERY).unwrap();
        let inp = rt.input::<SketchQuery>(names::SKETCH_QUERY).unwrap();
        assert_eq!(ports::qos_of(names::SKETCH_QUERY).unwrap().borrowed, 1);
        for id in 1..=3u64 {
            let mut s = out.publisher.loan_uninit().unwrap();
            s.user_header_mut().seq = id;
            let q = SketchQuery {
                query_id: id,
                ..SketchQuery::default()
            };
            s.write_payload(q).send().unwrap();
        }
        let (h, q) = inp.receive_newest().unwrap().expect("samples wait");
        assert_eq!((h.seq, q.query_id), (3, 3));
        assert!(inp.receive_newest().unwrap().is_none());
        drop((out, inp, rt));
        remove_run_leftovers(&prefix).unwrap();
    }

    /// A subscriber created after the last send (a restarted stage) gets the history sample as
    /// soon as it announces itself, not at the publisher's next send, which may never come.
    #[test]
    fn a_stage_that_announces_itself_gets_the_history_at_once() {
        let prefix = unique_prefix("ready");
        let encoder = Runtime::new(&prefix, "encoder").unwrap();
        let fs = encoder
            .slice_output::<f32>(names::SKETCH_FEATURES, 4)
            .unwrap();
        let s = fs.publisher.loan_slice_uninit(4).unwrap();
        let mut s = s.write_from_fn(|i| i as f32);
        s.user_header_mut().query_id = 5;
        s.send().unwrap();

        let detector = Runtime::new(&prefix, "detector").unwrap();
        let inp = detector.slice_input::<f32>(names::SKETCH_FEATURES).unwrap();
        assert!(
            inp.subscriber.receive().unwrap().is_none(),
            "nothing before"
        );
        detector.announce_ready();
        let mut woke = Vec::new();
        let exit = encoder
            .run(&[], Some(Duration::from_secs(10)), |w| {
                woke.push(w);
                Flow::Stop
            })
            .unwrap();
        assert_eq!((exit, woke), (Exit::Stopped, vec![Wake::PeerReady]));
        let got = inp
            .subscriber
            .receive()
            .unwrap()
            .expect("history delivered");
        assert_eq!(got.user_header().query_id, 5);
        // ...and the detector was woken for it.
        let mut events = 0;
        inp.listener.try_wait(|_| events += 1).unwrap();
        assert!(events > 0);
        drop(got);
        drop((fs, inp, encoder, detector));
        remove_run_leftovers(&prefix).unwrap();
    }

    #[test]
    fn monotonic_clock_moves_forward() {
        let a = now_ns();
        let b = now_ns();
        assert!(b >= a && a > 0);
    }
}
