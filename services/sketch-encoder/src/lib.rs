//! The sketch encoder process: `sketch/query` → the graph encoder (RDP, stroke graph, EdgeConv
//! GCN) → Fs, `C` floats, written into a loaned `sketch/features` sample.
//!
//! Fs is recomputed only when the query id changes (a lock-step source resends the current query
//! for every frame); the service's history of 1 hands the current Fs to a detector that starts or
//! restarts later. A malformed query is logged and answered with the previous query's Fs (tagged
//! with the new id), so that the detector, which waits for Fs of a frame's query, never stalls.

use anyhow::Context;
use sketchgrasp_ipc_types::{names, Header, SketchQuery, Stage, TensorMeta};
use sketchgrasp_service_runtime::{log, now_ns, Flow, NetworkArgs, Runtime, StampExt, Wake};
use sketchgrasp_sketch::{Sketch, Stroke};

const NAME: &str = "sketch-encoder";

/// sketch/query -> sketch/features
#[derive(clap::Parser, Clone, Debug)]
pub struct Args {
    #[command(flatten)]
    pub net: NetworkArgs,
}

/// Turns a query message (untrusted) into a sketch the encoder accepts.
pub fn query_to_sketch(q: &SketchQuery) -> anyhow::Result<Sketch> {
    let strokes = q.strokes()?;
    let mut sketch = Sketch::new(strokes.iter().map(|s| Stroke::new(s.to_vec())).collect());
    sketch.word = Some(q.category.as_str().to_string()).filter(|w| !w.is_empty());
    sketch
        .validate(sketchgrasp_sketch::CoordRange::Real)
        .context("query sketch")?;
    Ok(sketch)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let net = args.net.model.load()?;
    let channels = net.config().feature_channels();
    let rt = Runtime::new(&args.net.common.prefix, args.net.common.node_name(NAME))?;
    let queries = rt.input::<SketchQuery>(names::SKETCH_QUERY)?;
    let out = rt.slice_output::<f32>(names::SKETCH_FEATURES, channels)?;
    log!(NAME, "sketch-encoder ready (C = {channels})");
    let mut last_id = 0u64;
    // The last sketch encoded: its Fs, category and query id.
    let mut kept: Option<(Vec<f32>, sketchgrasp_ipc_types::Category, u64)> = None;
    // Peers re-deliver their history to this (re)started stage; see Runtime::announce_ready.
    rt.announce_ready();
    rt.run(&[queries.wait()], None, |wake| {
        if wake != Wake::Input(0) {
            return Flow::Continue;
        }
        // Only the newest query matters; each is copied out and released before the next is
        // received (the service lends one sample per subscriber).
        let (header, q) = match queries.receive_newest() {
            Ok(Some(newest)) => newest,
            Ok(None) => return Flow::Continue,
            Err(e) => {
                log!(NAME, "receiving a query failed: {e}");
                return Flow::Continue;
            }
        };
        let t = now_ns();
        if q.query_id == last_id {
            return Flow::Continue;
        }
        let publish = |fs: &[f32], category| -> anyhow::Result<()> {
            let s = out.publisher.loan_slice_uninit(channels)?;
            let mut s = s.write_from_slice(fs);
            let h: &mut Header = s.user_header_mut();
            *h = header;
            h.query_id = q.query_id;
            h.category = category;
            h.tensor = TensorMeta {
                height: 1,
                width: 1,
                channels: channels as u32,
                stride: 0,
            };
            h.mark_stage(Stage::SketchEncoder, t);
            s.send()?;
            out.notify()?;
            Ok(())
        };
        let encoded = query_to_sketch(&q).and_then(|sketch| Ok(net.encode_sketch(&sketch)?));
        // Handled once per id: a rejected query is not retried for every frame that carries it.
        last_id = q.query_id;
        match encoded {
            Ok(fs) => match publish(&fs, q.category) {
                Ok(()) => {
                    log!(NAME, "query {} ({:?}) encoded", q.query_id, q.category);
                    kept = Some((fs, q.category, q.query_id));
                }
                Err(e) => log!(NAME, "query {}: publishing Fs failed: {e:#}", q.query_id),
            },
            // The detector holds frames of a newer query until its Fs comes: answering a rejected
            // query with the previous sketch's Fs keeps the graph running on the old target.
            Err(e) => match &kept {
                Some((fs, category, id)) => {
                    log!(
                        NAME,
                        "query {} rejected: {e:#}; keeping query {id} ({category:?})",
                        q.query_id
                    );
                    if let Err(e) = publish(fs, *category) {
                        log!(NAME, "query {}: publishing Fs failed: {e:#}", q.query_id);
                    }
                }
                None => log!(
                    NAME,
                    "query {} rejected: {e:#}; no earlier query to keep",
                    q.query_id
                ),
            },
        }
        Flow::Continue
    })?;
    Ok(())
}
