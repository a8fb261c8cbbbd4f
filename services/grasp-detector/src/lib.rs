//! The grasp detector process: `image/features` (Fc) and `sketch/features` (Fs) → fusion (folded
//! into the heads once per sketch), RPN, ROI head, decoding → the top-k grasps on
//! `grasp/detections`, in the camera frame's pixels (the image encoder ran the network on the frame
//! resized to the model's input).
//!
//! Fc is read in place from the image encoder's shared-memory sample through a tensor view; the
//! service checks, per map, that the payload lies in a `/dev/shm` mapping of this run and counts
//! maps read in place versus not (printed at exit: `in_place=N copied=M`).
//!
//! A frame tagged with a newer query than the current Fs is held (one borrowed sample) until that
//! Fs arrives, so a query switch never mixes a new scene with an old sketch. A newer frame
//! replaces a held one.

use anyhow::bail;
use faer::Par;
use sketchgrasp_detector::resize::to_frame;
use sketchgrasp_detector::FoldedQuery;
use sketchgrasp_ipc_types::{names, GraspDetections, GraspRect, Header, Stage, MAX_DETECTIONS};
use sketchgrasp_model::{Nhwc, TensorView};
use sketchgrasp_service_runtime::{
    log, mapping_of, now_ns, Flow, NetworkArgs, Runtime, StampExt, Wake,
};

const NAME: &str = "grasp-detector";

/// image/features + sketch/features -> grasp/detections
#[derive(clap::Parser, Clone, Debug)]
pub struct Args {
    #[command(flatten)]
    pub net: NetworkArgs,
    /// Grasps per frame (at most 32).
    #[arg(long, default_value_t = 10)]
    pub top_k: usize,
    /// Threads for the heads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// The current sketch: folded weights plus the header of its Fs (stamps of the query's stages).
struct Query {
    id: u64,
    folded: FoldedQuery,
    header: Header,
}

/// Checks a feature map's header against its payload and the network: `views` maps of the
/// header's size (1, or 2 with the model's mirrored view).
pub fn check_features(
    h: &Header,
    len: usize,
    channels: usize,
    views: usize,
) -> anyhow::Result<Nhwc> {
    let t = h.tensor;
    if t.channels as usize != channels {
        bail!(
            "frame {}: Fc has {} channels, the network has {channels}",
            h.seq,
            t.channels
        );
    }
    if t.is_empty() || t.len() * views != len {
        bail!(
            "frame {}: Fc header says {views} view(s) of {}x{}x{} = {} floats, the payload has \
             {len} (the image encoder and the detector must load the same model.toml: \
             inference.mirror sets the views)",
            h.seq,
            t.height,
            t.width,
            t.channels,
            t.len() * views
        );
    }
    Ok(Nhwc::new(
        views,
        t.height as usize,
        t.width as usize,
        t.channels as usize,
    ))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.top_k == 0 || args.top_k > MAX_DETECTIONS {
        bail!("--top-k {} must be within 1..={MAX_DETECTIONS}", args.top_k);
    }
    let par = if args.threads == 1 {
        Par::Seq
    } else {
        Par::rayon(args.threads)
    };
    let net = args.net.model.load()?.with_parallelism(par);
    let channels = net.config().feature_channels();
    let views = net.views();
    let rt = Runtime::new(&args.net.common.prefix, args.net.common.node_name(NAME))?;
    let maps = rt.slice_input::<f32>(names::IMAGE_FEATURES)?;
    let sketches = rt.slice_input::<f32>(names::SKETCH_FEATURES)?;
    let out = rt.output::<GraspDetections>(names::GRASP_DETECTIONS)?;
    log!(
        NAME,
        "grasp-detector ready (C = {channels}, {views} view(s) per frame, top {})",
        args.top_k
    );

    let mut query: Option<Query> = None;
    let mut held = None;
    let (mut in_place, mut copied, mut frames) = (0u64, 0u64, 0u64);
    let shm_tag = format!("/dev/shm/{}", args.net.common.prefix);
    // Peers re-deliver their history to this (re)started stage; see Runtime::announce_ready.
    rt.announce_ready();
    rt.run(&[maps.wait(), sketches.wait()], None, |wake| {
        match wake {
            Wake::Input(1) => {
                while let Ok(Some(s)) = sketches.subscriber.receive() {
                    let h = *s.user_header();
                    if s.payload().len() != channels {
                        log!(
                            NAME,
                            "query {}: Fs has {} values, expected {channels}; skipped",
                            h.query_id,
                            s.payload().len()
                        );
                        continue;
                    }
                    match net.fold_query(s.payload()) {
                        Ok(folded) => {
                            query = Some(Query {
                                id: h.query_id,
                                folded,
                                header: h,
                            });
                            log!(NAME, "query {} ({:?}) active", h.query_id, h.category);
                        }
                        Err(e) => log!(NAME, "query {}: {e}; skipped", h.query_id),
                    }
                }
            }
            Wake::Input(0) => {
                while let Ok(Some(s)) = maps.subscriber.receive() {
                    held = Some((s, now_ns())); // newest wins; an older held map is released
                }
            }
            _ => return Flow::Continue,
        }
        let ready = match (&held, &query) {
            (Some((s, _)), Some(q)) => s.user_header().query_id <= q.id,
            _ => false,
        };
        if !ready {
            return Flow::Continue;
        }
        let (map, t) = held.take().expect("checked above");
        let q = query.as_ref().expect("checked above");
        frames += 1;
        let result = (|| -> anyhow::Result<()> {
            let header = *map.user_header();
            let shape = check_features(&header, map.payload().len(), channels, views)?;
            match mapping_of(map.payload().as_ptr() as *const u8) {
                Some(path) if path.starts_with(&shm_tag) => in_place += 1,
                _ => copied += 1,
            }
            let fc = TensorView::new(map.payload(), shape)?;
            let grasps = net.detect(fc, &q.folded, args.top_k)?;
            // The image encoder resized the frame to the network's input: back to camera pixels.
            let stride = net.config().trunk.stride();
            let seen = (shape.w * stride, shape.h * stride);
            let frame = (header.frame.width as usize, header.frame.height as usize);
            let grasps: Vec<_> = if frame.0 == 0 || frame.1 == 0 {
                grasps // no frame size in the header: leave them as the network saw them
            } else {
                grasps.iter().map(|g| to_frame(g, seen, frame)).collect()
            };
            let mut det = GraspDetections::default();
            for (slot, g) in det.grasps.iter_mut().zip(&grasps) {
                *slot = GraspRect::from(*g);
            }
            det.count = grasps.len().min(MAX_DETECTIONS) as u32;
            let sample = out.publisher.loan_uninit()?;
            let mut sample = sample.write_payload(det);
            let hd: &mut Header = sample.user_header_mut();
            *hd = header;
            // The detections belong to the query they were computed with.
            hd.query_id = q.id;
            hd.category = q.header.category;
            for stage in [Stage::SketchSource, Stage::SketchEncoder] {
                *hd.stamp_mut(stage) = *q.header.stamp(stage);
            }
            hd.mark_stage(Stage::GraspDetector, t);
            sample.send()?;
            out.notify()?;
            Ok(())
        })();
        if let Err(e) = result {
            log!(NAME, "map skipped: {e:#}");
        }
        Flow::Continue
    })?;
    // The proof of zero-copy, checked per map: read where the image encoder wrote it.
    println!("[{NAME}] frames={frames} in_place={in_place} copied={copied}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_ipc_types::TensorMeta;

    #[test]
    fn a_feature_map_that_disagrees_with_its_header_is_named() {
        let h = Header {
            seq: 2,
            tensor: TensorMeta {
                height: 8,
                width: 10,
                channels: 32,
                stride: 16,
            },
            ..Header::default()
        };
        assert_eq!(
            check_features(&h, 8 * 10 * 32, 32, 1).unwrap(),
            Nhwc::new(1, 8, 10, 32)
        );
        assert_eq!(
            check_features(&h, 2 * 8 * 10 * 32, 32, 2).unwrap(),
            Nhwc::new(2, 8, 10, 32)
        );
        let err = check_features(&h, 100, 32, 1).unwrap_err().to_string();
        assert!(err.contains("frame 2") && err.contains("100"), "{err}");
        let err = check_features(&h, 8 * 10 * 32, 64, 1)
            .unwrap_err()
            .to_string();
        assert!(err.contains("32 channels"), "{err}");
        // One view where the model asks for two: the encoder ran another model.toml.
        let err = check_features(&h, 8 * 10 * 32, 32, 2)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("2 view(s)") && err.contains("inference.mirror"),
            "{err}"
        );
    }
}
