//! The run's services and ports: every pub/sub service sized from `sketchgrasp-ipc-types`, each
//! paired with an event service of the same name ([`Output`] = publisher + notifier, [`Input`] =
//! subscriber + listener).

use std::fmt::Debug;
use std::rc::Rc;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use sketchgrasp_ipc_types::{self as types, Header, Qos};

use crate::{Attach, Runtime, RuntimeError, PAYLOAD_ALIGNMENT};

/// An event-service builder with the pipeline's sizing.
pub(crate) fn open_event(
    node: &Node<ipc::Service>,
    service: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, RuntimeError> {
    let name = service_name(service)?;
    node.service_builder(&name)
        .event()
        .max_notifiers(types::EVENT_MAX_NOTIFIERS)
        .max_listeners(types::EVENT_MAX_LISTENERS)
        .event_id_max_value(types::EVENT_ID_MAX)
        .notifier_dead_event(EventId::new(types::EVENT_PEER_DEAD))
        .open_or_create()
        .map_err(|e| RuntimeError::Service {
            service: format!("{service} (event)"),
            detail: format!("{e:?}"),
        })
}

fn service_name(service: &str) -> Result<ServiceName, RuntimeError> {
    ServiceName::new(service).map_err(|_| RuntimeError::BadServiceName(service.to_string()))
}

pub(crate) fn qos_of(service: &str) -> Result<Qos, RuntimeError> {
    types::qos(service).ok_or_else(|| RuntimeError::UnknownService(service.to_string()))
}

macro_rules! pubsub_builder {
    ($node:expr, $service:expr, $payload:ty) => {{
        let qos = qos_of($service)?;
        let name = service_name($service)?;
        let factory = $node
            .service_builder(&name)
            .publish_subscribe::<$payload>()
            .user_header::<Header>()
            .payload_alignment(Alignment::new(PAYLOAD_ALIGNMENT).expect("64 is a power of two"))
            .max_publishers(qos.max_publishers)
            .max_subscribers(qos.max_subscribers)
            .subscriber_max_buffer_size(qos.buffer)
            .subscriber_max_borrowed_samples(qos.borrowed)
            .history_size(qos.history)
            .enable_safe_overflow(qos.safe_overflow)
            .open_or_create()
            .map_err(|e| RuntimeError::Service {
                service: $service.to_string(),
                detail: format!("{e:?}"),
            })?;
        (factory, qos)
    }};
}

/// A publisher and the notifier that wakes its subscribers.
pub struct Output<P: Debug + IceoryxSend + ?Sized + 'static> {
    pub publisher: Rc<Publisher<ipc::Service, P, Header>>,
    pub notifier: Rc<Notifier<ipc::Service>>,
    pub service: &'static str,
}

impl<P: Debug + IceoryxSend + ?Sized> Output<P> {
    /// Wakes the subscribers; call after every `send()`.
    pub fn notify(&self) -> Result<(), RuntimeError> {
        self.notifier
            .notify_with_custom_event_id(EventId::new(types::EVENT_SAMPLE))
            .map(|_| ())
            .map_err(|e| RuntimeError::Io {
                service: self.service.to_string(),
                what: "notify",
                detail: format!("{e:?}"),
            })
    }
}

/// A subscriber and the listener that says when it has samples.
pub struct Input<P: Debug + IceoryxSend + ?Sized + 'static> {
    pub subscriber: Subscriber<ipc::Service, P, Header>,
    pub listener: Listener<ipc::Service>,
    pub service: &'static str,
}

impl<P: Debug + IceoryxSend + ?Sized> Input<P> {
    /// This input as a WaitSet attachment without a deadline.
    pub fn wait(&self) -> Attach<'_> {
        Attach {
            listener: &self.listener,
            deadline: None,
        }
    }
    /// This input as a WaitSet attachment that also wakes when nothing came for `deadline`.
    pub fn wait_with_deadline(&self, deadline: Duration) -> Attach<'_> {
        Attach {
            listener: &self.listener,
            deadline: Some(deadline),
        }
    }
}

impl<P: Debug + ZeroCopySend + Copy + 'static> Input<P> {
    /// Drains the subscriber and returns a copy of the newest sample (header and payload), or
    /// `None` when nothing waits. Each sample is released before the next is received, so this
    /// works with one borrowed sample per subscriber; holding the previous sample while asking
    /// for the next fails with `ExceedsMaxBorrows` once two samples wait (a restarted
    /// subscriber finds the history sample and the newest one).
    pub fn receive_newest(&self) -> Result<Option<(Header, P)>, RuntimeError> {
        let mut newest = None;
        loop {
            match self.subscriber.receive() {
                Ok(Some(s)) => newest = Some((*s.user_header(), *s.payload())),
                Ok(None) => return Ok(newest),
                Err(e) => {
                    return Err(RuntimeError::Io {
                        service: self.service.to_string(),
                        what: "receive",
                        detail: format!("{e:?}"),
                    })
                }
            }
        }
    }
}

fn port_err(service: &str, port: &'static str, e: impl Debug) -> RuntimeError {
    RuntimeError::Port {
        service: service.to_string(),
        port,
        detail: format!("{e:?}"),
    }
}

impl Runtime {
    /// A publisher of a fixed-size payload.
    pub fn output<P: Debug + ZeroCopySend + 'static>(
        &self,
        service: &'static str,
    ) -> Result<Output<P>, RuntimeError> {
        let (factory, qos) = pubsub_builder!(self.node, service, P);
        let publisher = factory
            .publisher_builder()
            .max_loaned_samples(qos.loaned)
            .create();
        self.with_notifier(service, publisher)
    }

    /// A publisher of a slice payload, every slot statically allocated at `max_len` elements:
    /// the shared memory is sized once, on purpose, and never reallocated.
    pub fn slice_output<E: Debug + ZeroCopySend + 'static>(
        &self,
        service: &'static str,
        max_len: usize,
    ) -> Result<Output<[E]>, RuntimeError> {
        let (factory, qos) = pubsub_builder!(self.node, service, [E]);
        let publisher = factory
            .publisher_builder()
            .max_loaned_samples(qos.loaned)
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .create();
        self.with_notifier(service, publisher)
    }

    /// A subscriber of a fixed-size payload.
    pub fn input<P: Debug + ZeroCopySend + 'static>(
        &self,
        service: &'static str,
    ) -> Result<Input<P>, RuntimeError> {
        let (factory, qos) = pubsub_builder!(self.node, service, P);
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create();
        self.with_listener(service, subscriber)
    }

    /// A subscriber of a slice payload.
    pub fn slice_input<E: Debug + ZeroCopySend + 'static>(
        &self,
        service: &'static str,
    ) -> Result<Input<[E]>, RuntimeError> {
        let (factory, qos) = pubsub_builder!(self.node, service, [E]);
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create();
        self.with_listener(service, subscriber)
    }

    /// A created publisher (or why not) paired with its notifier, registered for re-delivery.
    fn with_notifier<P: Debug + IceoryxSend + ?Sized + 'static>(
        &self,
        service: &'static str,
        publisher: Result<Publisher<ipc::Service, P, Header>, impl Debug>,
    ) -> Result<Output<P>, RuntimeError> {
        let publisher = publisher.map_err(|e| port_err(service, "publisher", e))?;
        let notifier = open_event(&self.node, service)?
            .notifier_builder()
            .create()
            .map_err(|e| port_err(service, "notifier", e))?;
        let out = Output {
            publisher: Rc::new(publisher),
            notifier: Rc::new(notifier),
            service,
        };
        self.register(&out);
        Ok(out)
    }

    /// A created subscriber (or why not) paired with its listener.
    fn with_listener<P: Debug + IceoryxSend + ?Sized + 'static>(
        &self,
        service: &'static str,
        subscriber: Result<Subscriber<ipc::Service, P, Header>, impl Debug>,
    ) -> Result<Input<P>, RuntimeError> {
        let subscriber = subscriber.map_err(|e| port_err(service, "subscriber", e))?;
        let listener = open_event(&self.node, service)?
            .listener_builder()
            .create()
            .map_err(|e| port_err(service, "listener", e))?;
        Ok(Input {
            subscriber,
            listener,
            service,
        })
    }
}
