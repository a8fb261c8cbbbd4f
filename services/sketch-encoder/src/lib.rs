//! The sketch encoder process: `sketch/query` → the graph encoder (RDP, stroke graph, EdgeConv
//! GCN) → Fs, `C` floats, written into a loaned `sketch/features` sample.
//!
//! Fs is recomputed only when the query id changes (a lock-step source resends the current query
//! for every frame); the service's history of 1 hands the current Fs to a detector that starts or
//! restarts later. A malformed query is logged and skipped.

use anyhow::Context;
use sketchgrasp_ipc_types::{names, Header, SketchQuery, Stage, TensorMeta};
use sketchgrasp_service_runtime::{
    log, now_ns, CommonArgs, Flow, ModelArgs, Runtime, StampExt, Wake,
};
use sketchgrasp_sketch::{Sketch, Stroke};

const NAME: &str = "sketch-encoder";

#[derive(clap::Parser, Clone, Debug)]
#[command(
    name = "sketchgrasp-sketch-encoder",
    about = "sketch/query -> sketch/features"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub model: ModelArgs,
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
    let net = args.model.load()?;
    let channels = net.config().feature_channels();
    let rt = Runtime::new(&args.common.prefix, args.common.node_name(NAME))?;
    let queries = rt.input::<SketchQuery>(names::SKETCH_QUERY)?;
    let out = rt.slice_output::<f32>(names::SKETCH_FEATURES, channels)?;
    log!(NAME, "sketch-encoder ready (C = {channels})");
    let mut last_id = 0u64;
    rt.run(&[queries.wait()], None, |wake| {
        if wake != Wake::Input(0) {
            return Flow::Continue;
        }
        // Only the newest query matters.
        let mut newest = None;
        loop {
            match queries.subscriber.receive() {
                Ok(Some(s)) => newest = Some(s),
                Ok(None) => break,
                Err(e) => {
                    log!(NAME, "receiving a query failed: {e:?}");
                    break;
                }
            }
        }
        let Some(sample) = newest else {
            return Flow::Continue;
        };
        let t = now_ns();
        let q = sample.payload();
        if q.query_id == last_id {
            return Flow::Continue;
        }
        let result = (|| -> anyhow::Result<()> {
            let sketch = query_to_sketch(q)?;
            let fs = net.encode_sketch(&sketch)?;
            let s = out.publisher.loan_slice_uninit(channels)?;
            let mut s = s.write_from_slice(&fs);
            let h: &mut Header = s.user_header_mut();
            *h = *sample.user_header();
            h.query_id = q.query_id;
            h.category = q.category;
            h.tensor = TensorMeta {
                height: 1,
                width: 1,
                channels: channels as u32,
                stride: 0,
            };
            h.mark_received(Stage::SketchEncoder, t);
            h.mark_computed(Stage::SketchEncoder);
            h.mark_published(Stage::SketchEncoder);
            s.send()?;
            out.notify()?;
            Ok(())
        })();
        match result {
            Ok(()) => {
                last_id = q.query_id;
                log!(NAME, "query {} ({:?}) encoded", q.query_id, q.category);
            }
            Err(e) => log!(NAME, "query {} skipped: {e:#}", q.query_id),
        }
        Flow::Continue
    })?;
    Ok(())
}
