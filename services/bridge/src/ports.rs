//! The shared-memory side of the crossing topics: the subscriber of each topic that leaves this
//! host (its samples go to the link as [`wire`] frames), and the publisher of each topic that
//! arrives, with the inbound thread that checks frames, moves their stamps onto this host's
//! clock and publishes them, then wakes the subscribers.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{anyhow, bail};
use sketchgrasp_ipc_types::{names, SketchQuery};
use sketchgrasp_service_runtime::{log, Input, Output, Runtime};
use zenoh::Wait;

use crate::link::{offset_of, Peers};
use crate::wire;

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

/// The subscriber side of an outgoing topic.
pub(crate) enum OutPort {
    Bytes(Input<[u8]>),
    Floats(Input<[f32]>),
    Query(Input<SketchQuery>),
}

impl OutPort {
    pub(crate) fn open(rt: &Runtime, name: &'static str, kind: Kind) -> anyhow::Result<Self> {
        Ok(match kind {
            Kind::Bytes => OutPort::Bytes(rt.slice_input(name)?),
            Kind::Floats => OutPort::Floats(rt.slice_input(name)?),
            Kind::Query => OutPort::Query(rt.input(name)?),
        })
    }

    pub(crate) fn attach(&self) -> sketchgrasp_service_runtime::Attach<'_> {
        match self {
            OutPort::Bytes(i) => i.wait(),
            OutPort::Floats(i) => i.wait(),
            OutPort::Query(i) => i.wait(),
        }
    }

    pub(crate) fn service(&self) -> &'static str {
        match self {
            OutPort::Bytes(i) => i.service,
            OutPort::Floats(i) => i.service,
            OutPort::Query(i) => i.service,
        }
    }

    /// Sends every waiting sample over the link, oldest first.
    pub(crate) fn forward(&self, publisher: &zenoh::pubsub::Publisher<'_>) -> anyhow::Result<()> {
        let put = |frame: Vec<u8>| {
            publisher
                .put(frame)
                .wait()
                .map_err(|e| anyhow!("zenoh put: {e}"))
        };
        macro_rules! drain {
            ($input:expr, $bytes:expr) => {
                while let Some(s) = $input
                    .subscriber
                    .receive()
                    .map_err(|e| anyhow!("receive: {e:?}"))?
                {
                    put(wire::encode(s.user_header(), $bytes(s.payload())))?;
                }
            };
        }
        match self {
            OutPort::Bytes(i) => drain!(i, std::convert::identity::<&[u8]>),
            OutPort::Floats(i) => drain!(i, f32_bytes),
            OutPort::Query(i) => drain!(i, query_bytes),
        }
        Ok(())
    }
}

fn f32_bytes(p: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding; the bytes are only read.
    unsafe { std::slice::from_raw_parts(p.as_ptr().cast::<u8>(), std::mem::size_of_val(p)) }
}

fn query_bytes(q: &SketchQuery) -> &[u8] {
    // SAFETY: SketchQuery is repr(C) plain data; the bytes are only read.
    unsafe {
        std::slice::from_raw_parts(
            (q as *const SketchQuery).cast::<u8>(),
            std::mem::size_of::<SketchQuery>(),
        )
    }
}

/// The publisher side of an incoming topic; slice publishers are made at the first frame's
/// size (and made again if a later frame is larger).
enum InPort {
    Bytes(Option<(Output<[u8]>, usize)>),
    Floats(Option<(Output<[f32]>, usize)>),
    Query(Output<SketchQuery>),
}

impl InPort {
    fn open(rt: &Runtime, name: &'static str, kind: Kind) -> anyhow::Result<Self> {
        Ok(match kind {
            Kind::Bytes => InPort::Bytes(None),
            Kind::Floats => InPort::Floats(None),
            Kind::Query => InPort::Query(rt.output(name)?),
        })
    }

    fn elem(&self) -> usize {
        match self {
            InPort::Bytes(_) => 1,
            InPort::Floats(_) => 4,
            InPort::Query(_) => std::mem::size_of::<SketchQuery>(),
        }
    }

    fn publish(
        &mut self,
        rt: &Runtime,
        name: &'static str,
        header: sketchgrasp_ipc_types::Header,
        payload: &[u8],
    ) -> anyhow::Result<()> {
        macro_rules! slice {
            ($slot:expr, $elem:ty) => {{
                let n = payload.len() / std::mem::size_of::<$elem>();
                if $slot.as_ref().is_none_or(|(_, cap)| *cap < n) {
                    *$slot = None;
                    *$slot = Some((rt.slice_output::<$elem>(name, n)?, n));
                }
                let (out, _) = $slot.as_ref().expect("made above");
                let mut sample = out
                    .publisher
                    .loan_slice_uninit(n)
                    .map_err(|e| anyhow!("loan: {e:?}"))?;
                // SAFETY: the slot holds n elements; exactly n × size bytes are copied in, so
                // every element is written before assume_init.
                let mut sample = unsafe {
                    std::ptr::copy_nonoverlapping(
                        payload.as_ptr(),
                        sample.payload_mut().as_mut_ptr().cast::<u8>(),
                        payload.len(),
                    );
                    sample.assume_init()
                };
                *sample.user_header_mut() = header;
                sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
                out.notify()?;
            }};
        }
        match self {
            InPort::Bytes(slot) => slice!(slot, u8),
            InPort::Floats(slot) => slice!(slot, f32),
            InPort::Query(out) => {
                if payload.len() != std::mem::size_of::<SketchQuery>() {
                    bail!("a query of {} bytes (expected one)", payload.len());
                }
                // SAFETY: exactly one SketchQuery's bytes, read unaligned; every bit pattern
                // is a valid SketchQuery (integers, floats, bytes; the sketch encoder checks
                // the counts of every query it reads).
                let query = unsafe { std::ptr::read_unaligned(payload.as_ptr().cast()) };
                let mut sample = out
                    .publisher
                    .loan_uninit()
                    .map_err(|e| anyhow!("loan: {e:?}"))?
                    .write_payload(query);
                *sample.user_header_mut() = header;
                sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
                out.notify()?;
            }
        }
        Ok(())
    }
}

/// The inbound thread: frames from the link, checked, put on this host's clock, published.
pub(crate) fn publish_inbound(
    prefix: &str,
    node: &str,
    ins: &[((&'static str, Kind), String)],
    peers: &Peers,
    stop: &AtomicBool,
    frames: &mpsc::Receiver<(usize, Vec<u8>)>,
) {
    let setup = || -> anyhow::Result<(Runtime, Vec<InPort>)> {
        let rt = Runtime::new(prefix, node)?;
        let ports = ins
            .iter()
            .map(|((name, kind), _)| InPort::open(&rt, name, *kind))
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok((rt, ports))
    };
    let (rt, mut ports) = match setup() {
        Ok(v) => v,
        Err(e) => {
            log!(node, "error: {e:#}; nothing is published from the link");
            return;
        }
    };
    let mut refused = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let Ok((i, frame)) = frames.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let ((name, _), from) = &ins[i];
        let port = &mut ports[i];
        let result = wire::decode(&frame, port.elem())
            .map_err(anyhow::Error::from)
            .and_then(|(mut header, payload)| {
                // Without an estimate yet the stamps stay on the sender's clock; the first
                // pong comes within a round trip of the link being up.
                if let Some(o) = offset_of(peers, from) {
                    wire::to_local_clock(&mut header, o.offset_ns);
                }
                port.publish(&rt, name, header, payload)
            });
        if let Err(e) = result {
            refused += 1;
            log!(
                node,
                "{name} from host {from}: dropped ({e:#}); {refused} so far"
            );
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
