//! The shared-memory side of the crossing topics. Each topic that leaves this host is read from
//! its local service and copied into its link service, which the [`tunnel`](crate::tunnel)
//! carries to the other hosts; each topic that arrives is taken from its link service, its
//! stamps moved onto this host's clock, published on the local service, then its subscribers
//! are woken.

use anyhow::{anyhow, bail};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use sketchgrasp_ipc_types::{names, Header, SketchQuery};
use sketchgrasp_service_runtime::{Input, Output, Runtime};

use crate::clock::to_local_clock;
use crate::tunnel::link_service;

/// The largest payload taken from the link: far above Fc at 1280×720 (about 7 MB), far below
/// what would hurt to publish.
pub(crate) const MAX_PAYLOAD: usize = 64 << 20;
/// How a topic's payload is laid out, for the ports and the size checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    Bytes,
    Floats,
    Query,
}

/// The topics a bridge can carry, with their shared-memory names.
pub(crate) fn topic(name: &str) -> anyhow::Result<(&'static str, Kind)> {
    let kind = match name {
        names::CAMERA_FRAME => Kind::Bytes,
        names::IMAGE_FEATURES | names::SKETCH_FEATURES => Kind::Floats,
        names::SKETCH_QUERY => Kind::Query,
        other if names::ALL.contains(&other) => {
            bail!("topic {other} cannot cross hosts (the bridge carries camera/frame, sketch/query, sketch/features and image/features); keep its publisher and subscribers on one host")
        }
        other => bail!("unknown topic {other:?}"),
    };
    let name = names::ALL
        .into_iter()
        .find(|n| *n == name)
        .expect("checked above");
    Ok((name, kind))
}

/// The subscriber side of an outgoing topic: the local topic in, its link service out.
pub(crate) enum OutPort {
    Bytes(Input<[u8]>, Publisher<ipc::Service, [u8], Header>),
    Floats(Input<[f32]>, Publisher<ipc::Service, [f32], Header>),
    Query(
        Input<SketchQuery>,
        Publisher<ipc::Service, SketchQuery, Header>,
    ),
}

/// A publisher of slices on a link service, grown by powers of two as frames get larger.
fn link_slice_publisher<E: std::fmt::Debug + ZeroCopySend + Copy>(
    rt: &Runtime,
    name: &str,
) -> anyhow::Result<Publisher<ipc::Service, [E], Header>> {
    link_service!(rt.node(), name, [E])?
        .publisher_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| anyhow!("publisher on the link service of {name}: {e:?}"))
}

impl OutPort {
    pub(crate) fn open(rt: &Runtime, name: &'static str, kind: Kind) -> anyhow::Result<Self> {
        Ok(match kind {
            Kind::Bytes => OutPort::Bytes(rt.slice_input(name)?, link_slice_publisher(rt, name)?),
            Kind::Floats => OutPort::Floats(rt.slice_input(name)?, link_slice_publisher(rt, name)?),
            Kind::Query => {
                let link = link_service!(rt.node(), name, SketchQuery)?
                    .publisher_builder()
                    .create()
                    .map_err(|e| anyhow!("publisher on the link service of {name}: {e:?}"))?;
                OutPort::Query(rt.input(name)?, link)
            }
        })
    }

    pub(crate) fn attach(&self) -> sketchgrasp_service_runtime::Attach<'_> {
        match self {
            OutPort::Bytes(i, _) => i.wait(),
            OutPort::Floats(i, _) => i.wait(),
            OutPort::Query(i, _) => i.wait(),
        }
    }

    pub(crate) fn service(&self) -> &'static str {
        match self {
            OutPort::Bytes(i, _) => i.service,
            OutPort::Floats(i, _) => i.service,
            OutPort::Query(i, _) => i.service,
        }
    }

    /// Copies every waiting sample into the link service, oldest first.
    pub(crate) fn forward(&self) -> anyhow::Result<()> {
        macro_rules! drain_slices {
            ($input:expr, $link:expr) => {
                while let Some(s) = $input
                    .subscriber
                    .receive()
                    .map_err(|e| anyhow!("receive: {e:?}"))?
                {
                    let mut out = $link
                        .loan_slice_uninit(s.payload().len())
                        .map_err(|e| anyhow!("loan on the link service: {e:?}"))?;
                    *out.user_header_mut() = *s.user_header();
                    out.write_from_slice(s.payload())
                        .send()
                        .map_err(|e| anyhow!("send on the link service: {e:?}"))?;
                }
            };
        }
        match self {
            OutPort::Bytes(i, link) => drain_slices!(i, link),
            OutPort::Floats(i, link) => drain_slices!(i, link),
            OutPort::Query(i, link) => {
                while let Some(s) = i
                    .subscriber
                    .receive()
                    .map_err(|e| anyhow!("receive: {e:?}"))?
                {
                    let mut out = link
                        .loan_uninit()
                        .map_err(|e| anyhow!("loan on the link service: {e:?}"))?
                        .write_payload(*s.payload());
                    *out.user_header_mut() = *s.user_header();
                    out.send()
                        .map_err(|e| anyhow!("send on the link service: {e:?}"))?;
                }
            }
        }
        Ok(())
    }
}

/// The publisher side of an incoming topic: its link service in, the local topic out. Slice
/// publishers are made at the first sample's size (and made again if a later one is larger).
pub(crate) enum InPort {
    Bytes(
        Subscriber<ipc::Service, [u8], Header>,
        Option<(Output<[u8]>, usize)>,
    ),
    Floats(
        Subscriber<ipc::Service, [f32], Header>,
        Option<(Output<[f32]>, usize)>,
    ),
    Query(
        Subscriber<ipc::Service, SketchQuery, Header>,
        Output<SketchQuery>,
    ),
}

impl InPort {
    pub(crate) fn open(rt: &Runtime, name: &'static str, kind: Kind) -> anyhow::Result<Self> {
        macro_rules! subscriber {
            ($payload:ty) => {
                link_service!(rt.node(), name, $payload)?
                    .subscriber_builder()
                    .create()
                    .map_err(|e| anyhow!("subscriber on the link service of {name}: {e:?}"))?
            };
        }
        Ok(match kind {
            Kind::Bytes => InPort::Bytes(subscriber!([u8]), None),
            Kind::Floats => InPort::Floats(subscriber!([f32]), None),
            Kind::Query => InPort::Query(subscriber!(SketchQuery), rt.output(name)?),
        })
    }

    /// Publishes every sample that came over the link, oldest first, each on this host's clock
    /// (`offset_ns`: the sender's clock minus ours; `None` before the first estimate, when the
    /// stamps stay on the sender's clock). Returns how many were published; a sample refused
    /// (too large) is dropped with the error, the rest are still published.
    pub(crate) fn publish(
        &mut self,
        rt: &Runtime,
        name: &'static str,
        offset_ns: Option<i64>,
    ) -> anyhow::Result<usize> {
        let restamp = |h: &Header| {
            let mut h = *h;
            if let Some(o) = offset_ns {
                to_local_clock(&mut h, o);
            }
            h
        };
        let mut published = 0;
        let mut refused = None;
        macro_rules! slices {
            ($link:expr, $slot:expr, $elem:ty) => {
                while let Some(s) = $link.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                    let n = s.payload().len();
                    if n * std::mem::size_of::<$elem>() > MAX_PAYLOAD {
                        refused = Some(anyhow!(
                            "a payload of {} bytes, over the {MAX_PAYLOAD}-byte limit",
                            n * std::mem::size_of::<$elem>()
                        ));
                        continue;
                    }
                    if $slot.as_ref().is_none_or(|(_, cap)| *cap < n) {
                        *$slot = None;
                        *$slot = Some((rt.slice_output::<$elem>(name, n)?, n));
                    }
                    let (out, _) = $slot.as_ref().expect("made above");
                    let mut sample = out
                        .publisher
                        .loan_slice_uninit(n)
                        .map_err(|e| anyhow!("loan: {e:?}"))?;
                    *sample.user_header_mut() = restamp(s.user_header());
                    sample
                        .write_from_slice(s.payload())
                        .send()
                        .map_err(|e| anyhow!("send: {e:?}"))?;
                    out.notify()?;
                    published += 1;
                }
            };
        }
        match self {
            InPort::Bytes(link, slot) => slices!(link, slot, u8),
            InPort::Floats(link, slot) => slices!(link, slot, f32),
            InPort::Query(link, out) => {
                while let Some(s) = link.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                    // Every bit pattern is a valid SketchQuery (integers, floats, bytes); the
                    // sketch encoder checks the counts of every query it reads.
                    let mut sample = out
                        .publisher
                        .loan_uninit()
                        .map_err(|e| anyhow!("loan: {e:?}"))?
                        .write_payload(*s.payload());
                    *sample.user_header_mut() = restamp(s.user_header());
                    sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
                    out.notify()?;
                    published += 1;
                }
            }
        }
        match refused {
            Some(e) => Err(e),
            None => Ok(published),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_streamed_topics_cross_and_others_are_named() {
        assert_eq!(topic("camera/frame").unwrap().1, Kind::Bytes);
        assert_eq!(topic("image/features").unwrap().1, Kind::Floats);
        assert_eq!(topic("sketch/query").unwrap().1, Kind::Query);
        let e = topic("grasp/outcome").unwrap_err().to_string();
        assert!(e.contains("grasp/outcome cannot cross hosts"), "{e}");
        assert!(topic("nope")
            .unwrap_err()
            .to_string()
            .contains("unknown topic"));
    }
}
