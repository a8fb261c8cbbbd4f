//! The link tunnel: iceoryx2's `iceoryx2-link` driving `iceoryx2-link-tunnel` over its Zenoh
//! carrier, on the bridge's own Zenoh session. It carries the `link/TOPIC` services between the
//! hosts' bridges, pub/sub only; nothing else in a host's shared memory is exported.
//!
//! The bridge drives the link itself, in its one loop. After forwarding a local sample into
//! `link/TOPIC` it propagates at once. When the carrier says a frame or an offer came (the
//! link's wake, relayed by a small thread into an event the loop waits on) it propagates, then
//! takes what came in, moves its stamps onto this host's clock and publishes it on the local
//! topic, then wakes that topic's subscribers. The tunnel's event relays are not used: the link
//! relays each service on its own channel, polled in turn, so a notification could overtake the
//! sample it announces, and our subscribers sleep until their event.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, Context};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use sketchgrasp_service_runtime::{config_for_prefix, log};

/// The names the link exports and mirrors: the crossing topics' link services only.
pub(crate) const LINK_PREFIX: &str = "link/";

/// The service `topic` crosses in.
pub(crate) fn link_service_name(topic: &str) -> String {
    format!("{LINK_PREFIX}{topic}")
}

/// Samples a link service's subscriber may queue between two propagations: a burst of frames
/// while the loop was busy is kept, an older one is overwritten.
pub(crate) const LINK_BUFFER: usize = 8;

/// A crossing topic's link service, the same on every host: this bridge and the link each
/// hold a publisher and a subscriber. The payload keeps its type's own alignment (the tunnel
/// lays samples out from the type's size and alignment, and refuses a slice element padded to
/// 64 bytes); the local topics keep theirs. iceoryx2 builds fixed-size and slice services
/// through different impls, hence the macro.
macro_rules! link_service {
    ($node:expr, $topic:expr, $payload:ty) => {{
        let name = $crate::tunnel::link_service_name($topic);
        let service_name = iceoryx2::prelude::ServiceName::new(&name)
            .map_err(|e| anyhow::anyhow!("service {name}: {e:?}"))?;
        $node
            .service_builder(&service_name)
            .publish_subscribe::<$payload>()
            .user_header::<sketchgrasp_ipc_types::Header>()
            .max_publishers(2)
            .max_subscribers(2)
            .subscriber_max_buffer_size($crate::tunnel::LINK_BUFFER)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("service {name}: {e:?}"))
    }};
}
pub(crate) use link_service;

type ZenohLink = Link<ipc::Service, iceoryx2_link_tunnel::Tunnel<ZenohCarrier>>;

/// This host's side of the tunnel.
pub(crate) struct Tunnel {
    link: ZenohLink,
    me: String,
    /// The last discovery or propagation failure logged, so a lasting one is logged once.
    last_failure: Option<String>,
}

impl Tunnel {
    /// The link for this host's shared memory (`prefix`), on `session`, as node `node_name`.
    pub(crate) fn open(
        session: &zenoh::Session,
        prefix: &str,
        node_name: &str,
        me: &str,
    ) -> anyhow::Result<Self> {
        let config = config_for_prefix(prefix)?;
        let carrier = ZenohCarrier::open(session.clone())
            .map_err(|e| anyhow!("the link tunnel's Zenoh carrier: {e:?}"))?;
        let name = NodeName::new(node_name).map_err(|e| anyhow!("node {node_name}: {e:?}"))?;
        let node = NodeBuilder::new()
            .config(&config)
            .name(&name)
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("the link's node: {e:?}"))?;
        let link = Link::new(node, iceoryx2_link_tunnel::Tunnel::new(carrier, &config))
            .with_filter(|name| name.as_str().starts_with(LINK_PREFIX));
        Ok(Self {
            link,
            me: me.to_string(),
            last_failure: None,
        })
    }

    /// Matches the link's bridges to the link services here and on the peers.
    pub(crate) fn discover(&mut self) {
        let result = self.link.discover().map_err(|e| format!("discovery: {e}"));
        self.note(result);
    }

    /// Moves what waits on every link service, both ways.
    pub(crate) fn propagate(&mut self) {
        let result = self
            .link
            .propagate()
            .map_err(|e| format!("propagation: {e}"));
        self.note(result);
    }

    fn note(&mut self, result: Result<(), String>) {
        match result {
            Ok(()) => {}
            Err(e) if self.last_failure.as_ref() != Some(&e) => {
                log!(
                    self.me,
                    "link tunnel {e} (iceoryx2's log above says which service); retried each cycle"
                );
                self.last_failure = Some(e);
            }
            Err(_) => {}
        }
    }

    /// Relays the link's wake (the carrier's: a frame or an offer came) into the ipc event
    /// service `wake_service` in `prefix`, from a thread; returns the listener the bridge's
    /// loop waits on (on `node`) and the thread, which ends once `stop` is set.
    pub(crate) fn relay_wakes(
        &mut self,
        node: &Node<ipc::Service>,
        prefix: &str,
        wake_service: &str,
        stop: Arc<AtomicBool>,
    ) -> anyhow::Result<(Listener<ipc::Service>, std::thread::JoinHandle<()>)> {
        let link_wake = self
            .link
            .listener()
            .map_err(|e| anyhow!("the link's wake: {e:?}"))?;
        let config = config_for_prefix(prefix)?;
        let service =
            ServiceName::new(wake_service).map_err(|e| anyhow!("service {wake_service}: {e:?}"))?;
        let listener = wake_event(node, &service)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("listener on {wake_service}: {e:?}"))?;
        let me = self.me.clone();
        let thread = std::thread::Builder::new()
            .name("bridge-wake".into())
            .spawn(move || {
                if let Err(e) = relay(&link_wake, &config, &service, &stop) {
                    log!(me, "error: relaying the link's wakes: {e:#}; inbound topics wait for the next tick");
                }
            })
            .context("starting the wake thread")?;
        Ok((listener, thread))
    }
}

/// The ipc event service the link's wakes are relayed into.
fn wake_event(
    node: &Node<ipc::Service>,
    service: &ServiceName,
) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    node.service_builder(service)
        .event()
        .open_or_create()
        .map_err(|e| anyhow!("service {}: {e:?}", service.as_str()))
}

fn relay(
    listener: &Listener<iceoryx2_link_backend::WakeService>,
    config: &iceoryx2::config::Config,
    service: &ServiceName,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let node = NodeBuilder::new()
        .config(config)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("node: {e:?}"))?;
    let notifier = wake_event(&node, service)?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("notifier: {e:?}"))?;
    while !stop.load(Ordering::Relaxed) {
        let woke = listener
            .timed_wait(|_| {}, Duration::from_millis(100))
            .map_err(|e| anyhow!("wait: {e:?}"))?;
        if woke > 0 {
            notifier.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
        }
    }
    Ok(())
}
