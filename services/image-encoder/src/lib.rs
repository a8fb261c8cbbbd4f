//! The image encoder process: the newest `camera/frame` → resized to the model's input width
//! (aspect kept; a frame of the input size is used as it is) → ImageNet normalisation → ResNet
//! trunk (conv1..layer3) → Fc, NHWC `V × H/s × W/s × C` for the trunk's stride s and the model's
//! V views (the frame; with `inference.mirror` then the frame mirrored left-right), computed directly
//! into a loaned `image/features` sample, which the detector then reads in place: the feature map
//! is never copied between processes. The header keeps the camera's frame size, from which the
//! detector maps its grasps back to camera pixels.
//!
//! Stale frames are dropped: when several frames wait, only the newest is encoded. A frame whose
//! payload does not match its header (or whose size the shared memory was not sized for) is
//! logged and skipped.

use anyhow::{bail, Context};
use faer::Par;
use sketchgrasp_detector::network::normalize_views_into;
use sketchgrasp_detector::resize::{check_fitted, fit_frame, input_size_for};
use sketchgrasp_ipc_types::{names, split_frame, Header, Stage, TensorMeta};
use sketchgrasp_model::{Nhwc, Tensor, TensorView, TensorViewMut};
use sketchgrasp_service_runtime::{log, now_ns, Flow, NetworkArgs, Runtime, StampExt, Wake};

const NAME: &str = "image-encoder";

/// camera/frame -> image/features
#[derive(clap::Parser, Clone, Debug)]
pub struct Args {
    #[command(flatten)]
    pub net: NetworkArgs,
    /// Largest network input the shared memory is sized for (never less than the model's input
    /// size, the default; frames are resized to the input width, so only a taller aspect ratio
    /// needs more).
    #[arg(long)]
    pub max_width: Option<u32>,
    #[arg(long)]
    pub max_height: Option<u32>,
    /// Threads for the trunk (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// Checks a frame header against its payload.
pub fn check_frame(h: &Header, payload_len: usize) -> anyhow::Result<(usize, usize)> {
    let (w, h_) = (h.frame.width as usize, h.frame.height as usize);
    if w == 0 || h_ == 0 {
        bail!("frame {} is {w}x{h_}: both sides must be positive", h.seq);
    }
    let expected = sketchgrasp_ipc_types::frame_len(w, h_);
    if payload_len != expected {
        bail!(
            "frame {} payload has {payload_len} bytes, a {w}x{h_} frame needs {expected}",
            h.seq
        );
    }
    Ok((w, h_))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let net = args.net.model.load()?;
    let cfg = net.config().clone();
    let stride = cfg.trunk.stride();
    let channels = cfg.feature_channels();
    let views = cfg.inference.views();
    // Never below the model's input size: every frame is resized to its width.
    let max_w = (args.max_width.unwrap_or(0) as usize).max(cfg.input.width);
    let max_h = (args.max_height.unwrap_or(0) as usize).max(cfg.input.height);
    let max_len = views * (max_w / stride) * (max_h / stride) * channels;
    let par = if args.threads == 1 {
        Par::Seq
    } else {
        Par::rayon(args.threads)
    };
    let rt = Runtime::new(&args.net.common.prefix, args.net.common.node_name(NAME))?;
    let frames = rt.slice_input::<u8>(names::CAMERA_FRAME)?;
    let out = rt.slice_output::<f32>(names::IMAGE_FEATURES, max_len)?;
    log!(
        NAME,
        "image-encoder ready (C = {channels}, {views} view(s) per frame, up to {max_w}x{max_h})"
    );
    // The normalised input is reused across frames: no allocation per frame at a fixed size.
    let mut input = Tensor::zeros(Nhwc::new(views, stride, stride, 3));
    // Peers re-deliver their history to this (re)started stage; see Runtime::announce_ready.
    rt.announce_ready();
    rt.run(&[frames.wait()], None, |wake| {
        if wake != Wake::Input(0) {
            return Flow::Continue;
        }
        let mut newest = None;
        loop {
            match frames.subscriber.receive() {
                Ok(Some(s)) => newest = Some(s),
                Ok(None) => break,
                Err(e) => {
                    log!(NAME, "receiving a frame failed: {e:?}");
                    break;
                }
            }
        }
        let Some(frame) = newest else {
            return Flow::Continue;
        };
        let t = now_ns();
        let result = (|| -> anyhow::Result<()> {
            let header = *frame.user_header();
            let (fw, fh) = check_frame(&header, frame.payload().len())?;
            let (rgb, _) = split_frame(frame.payload(), fw, fh)?;
            // Checked before resizing: a frame of an extreme aspect ratio would otherwise
            // allocate its resized copy before the shared-memory size check below.
            check_fitted(&cfg, fw, fh)?;
            let (w, h) = input_size_for(&cfg, fw, fh);
            if w > max_w || h > max_h {
                bail!(
                    "frame {} ({fw}x{fh}) runs at {w}x{h}, the service is sized for \
                     {max_w}x{max_h}; restart with --max-width/--max-height",
                    header.seq
                );
            }
            let (rgb, (w, h)) = fit_frame(&cfg, rgb, fw, fh);
            let in_shape = Nhwc::new(views, h, w, 3);
            if input.shape() != in_shape {
                input = Tensor::zeros(in_shape);
            }
            normalize_views_into(&rgb, input.view_mut())?;
            let out_shape = net.trunk().output_shape(in_shape)?;
            let n = out_shape.len();
            if n > max_len {
                bail!(
                    "frame {} ({fw}x{fh}, run at {w}x{h}) needs {n} floats of Fc, the service is \
                     sized for {max_w}x{max_h} ({max_len}); restart with --max-width/--max-height",
                    header.seq
                );
            }
            let sample = out.publisher.loan_slice_uninit(n)?;
            // SAFETY: f32 has no invalid bit patterns and the slot is mapped, initialised shared
            // memory (zero-filled at creation or an earlier map); the trunk overwrites all of it.
            let mut sample = unsafe { sample.assume_init() };
            net.trunk()
                .forward_into(
                    TensorView::new(input.data(), in_shape)?,
                    TensorViewMut::new(sample.payload_mut(), out_shape)?,
                    par,
                )
                .context("trunk")?;
            let hd: &mut Header = sample.user_header_mut();
            *hd = header;
            hd.tensor = TensorMeta {
                height: out_shape.h as u32,
                width: out_shape.w as u32,
                channels: out_shape.c as u32,
                stride: stride as u32,
            };
            hd.mark_stage(Stage::ImageEncoder, t);
            sample.send()?;
            out.notify()?;
            Ok(())
        })();
        if let Err(e) = result {
            log!(NAME, "frame skipped: {e:#}");
        }
        Flow::Continue
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_of_the_wrong_size_is_named() {
        let mut h = Header {
            seq: 4,
            ..Header::default()
        };
        h.frame.width = 160;
        h.frame.height = 128;
        let ok = sketchgrasp_ipc_types::frame_len(160, 128);
        assert_eq!(check_frame(&h, ok).unwrap(), (160, 128));
        let err = check_frame(&h, ok - 1).unwrap_err().to_string();
        assert!(err.contains("frame 4") && err.contains("160x128"), "{err}");
        // Any size is resized to the network's input, so only an empty frame is refused.
        h.frame.width = 150;
        let ok = sketchgrasp_ipc_types::frame_len(150, 128);
        assert_eq!(check_frame(&h, ok).unwrap(), (150, 128));
        h.frame.width = 0;
        let err = check_frame(&h, 0).unwrap_err().to_string();
        assert!(err.contains("must be positive"), "{err}");
    }
}
