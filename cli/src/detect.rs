//! `sketchgrasp detect`: one image and one sketch → ranked grasps as JSON, and the image with the
//! rotated grasp rectangles drawn on it.
//!
//! Weights: `--weights DIR` (a model directory: `model.toml` + `model.safetensors`); without it
//! `models/default/` of the working directory or a parent (the shipped model); otherwise
//! `--random-weights` must be given, which runs the paper's architecture on seeded random weights
//! (grasps are then meaningless).

use anyhow::{bail, Context, Result};
use sketchgrasp_detector::resize::to_frame;
use sketchgrasp_detector::Network;
use sketchgrasp_model::config::ModelConfig;
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_sketch::{load_one, Format, Selector};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// The colour image (PNG or JPEG), any size: it is resized to the model's input width and
    /// the grasps are reported in its pixels.
    #[arg(long)]
    image: PathBuf,
    /// The sketch file (QuickDraw ndjson raw or simplified, QuickDraw .bin, or our stroke JSON).
    #[arg(long)]
    sketch: PathBuf,
    /// Which sketch of the file (0-based, counting the sketches that loaded).
    #[arg(long, default_value_t = 0)]
    index: usize,
    /// Model directory (model.toml + model.safetensors); default: models/default/ here or in a parent directory.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Use the paper's architecture with seeded random weights instead of a trained model.
    #[arg(long, conflicts_with = "weights")]
    random_weights: bool,
    /// Seed of --random-weights.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// How many grasps to report.
    #[arg(long, default_value_t = 5)]
    top_k: usize,
    /// Write the grasps as JSON here (default: print to stdout).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the image with the grasps drawn on it here (PNG).
    #[arg(long)]
    png: Option<PathBuf>,
    /// Threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

fn load_network(args: &Args) -> Result<Network> {
    let dir = match (&args.weights, args.random_weights) {
        (Some(dir), _) => dir.clone(),
        (None, true) => {
            eprintln!(
                "WARNING: --random-weights: running the paper's architecture on seeded random \
                 weights (seed {}); the grasps below mean nothing",
                args.seed
            );
            return Network::random(&ModelConfig::paper(), args.seed)
                .context("building the random network");
        }
        (None, false) => {
            let dir = crate::model_dir::resolve(Path::new(crate::model_dir::DEFAULT));
            if !dir.is_dir() {
                bail!(
                    "no model: {}/ exists neither here nor above; pass --weights DIR \
                     (model.toml + model.safetensors) or --random-weights",
                    crate::model_dir::DEFAULT
                );
            }
            dir
        }
    };
    Network::load(&dir).with_context(|| format!("loading the model in {}", dir.display()))
}

pub fn run(args: Args) -> Result<()> {
    let par = sketchgrasp_model::ops::par_threads(args.threads);
    let image = load_image(&args.image)?;
    let (width, height) = (image.width() as usize, image.height() as usize);
    let sketch = load_one(&args.sketch, Format::Auto, &Selector::Index(args.index))
        .with_context(|| format!("reading sketch {}", args.sketch.display()))?;
    let net = load_network(&args)?.with_parallelism(par);

    // The network runs at its input width; the grasps come back in the image's pixels.
    let (fc, seen) = net
        .encode_frame(image.as_raw(), width, height)
        .with_context(|| format!("encoding image {}", args.image.display()))?;
    let fs = net
        .encode_sketch(&sketch)
        .with_context(|| format!("encoding sketch {} #{}", args.sketch.display(), args.index))?;
    let query = net.fold_query(&fs)?;
    let grasps: Vec<Grasp> = net
        .detect(fc.view(), &query, args.top_k)?
        .iter()
        .map(|g| to_frame(g, seen, (width, height)))
        .collect();

    // A struct, not `json!`, so the fields keep the Grasp's order (x, y, w, h, theta_deg, score).
    #[derive(serde::Serialize)]
    struct Output<'a> {
        grasps: &'a [Grasp],
    }
    let json = serde_json::to_string_pretty(&Output { grasps: &grasps })?;
    match &args.json {
        Some(path) => std::fs::write(path, json + "\n")
            .with_context(|| format!("writing {}", path.display()))?,
        None => println!("{json}"),
    }
    if let Some(path) = &args.png {
        let mut canvas = image;
        draw_grasps(&mut canvas, &grasps);
        canvas
            .save_with_format(path, image::ImageFormat::Png)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    eprintln!("{} grasps for a {width}×{height} image", grasps.len());
    Ok(())
}

/// The largest image side `detect` decodes, and the most bytes the decoder may allocate.
pub const MAX_IMAGE_SIDE: u32 = 16384;
const MAX_IMAGE_ALLOC: u64 = 1 << 30;

/// Reads a PNG or JPEG whole: a JPEG without its end-of-image marker (a cut file, which the
/// decoder would fill with grey) and images above [`MAX_IMAGE_SIDE`] are refused by name. The
/// decoder's error is part of the message, not a `source()` (it would print twice).
pub fn load_image(path: &Path) -> Result<image::RgbImage> {
    let name = path.display();
    let bytes = std::fs::read(path).map_err(|e| anyhow::anyhow!("reading image {name}: {e}"))?;
    let format = image::guess_format(&bytes)
        .map_err(|e| anyhow::anyhow!("reading image {name}: {e} (PNG or JPEG expected)"))?;
    if format == image::ImageFormat::Jpeg && !jpeg_is_complete(&bytes) {
        bail!(
            "reading image {name}: the JPEG is truncated ({} bytes, no end-of-image marker after \
             its last scan)",
            bytes.len()
        );
    }
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(&bytes), format);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(MAX_IMAGE_ALLOC);
    reader.limits(limits);
    let image = reader.decode().map_err(|e| {
        anyhow::anyhow!("reading image {name}: {e} (at most {MAX_IMAGE_SIDE} pixels a side)")
    })?;
    Ok(image.to_rgb8())
}

/// Whether a JPEG has an end-of-image marker (FF D9) after the start of its last scan (FF DA):
/// entropy-coded data escapes every FF, so a marker there is real; an EXIF thumbnail's EOI
/// comes before the main image's scans.
fn jpeg_is_complete(bytes: &[u8]) -> bool {
    let last_scan = bytes.windows(2).rposition(|w| w == [0xFF, 0xDA]);
    let last_eoi = bytes.windows(2).rposition(|w| w == [0xFF, 0xD9]);
    matches!((last_scan, last_eoi), (Some(s), Some(e)) if e > s)
}

/// Draws each grasp as a rotated rectangle: the jaws (the two sides across the closing axis) in
/// red, the opening sides in green; the best grasp is drawn last, on top, and thicker.
pub fn draw_grasps(img: &mut image::RgbImage, grasps: &[Grasp]) {
    for (rank, g) in grasps.iter().enumerate().rev() {
        let c = g.corners();
        let thick = if rank == 0 { 1 } else { 0 };
        let (jaw, open) = ([230, 30, 30], [40, 200, 60]);
        for (a, b, colour) in [(0, 1, open), (1, 2, jaw), (2, 3, open), (3, 0, jaw)] {
            draw_line(img, c[a], c[b], colour, thick);
        }
    }
}

/// A line by uniform sampling (one sample per pixel of length), clipped to the image.
fn draw_line(img: &mut image::RgbImage, a: [f32; 2], b: [f32; 2], colour: [u8; 3], thick: i64) {
    let len = ((b[0] - a[0]).hypot(b[1] - a[1])).ceil().max(1.0);
    if !len.is_finite() || len > 1.0e5 {
        return;
    }
    let steps = len as usize;
    for i in 0..=steps {
        let t = i as f32 / steps as f32;
        let (x, y) = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]));
        for dy in -thick..=thick {
            for dx in -thick..=thick {
                let (px, py) = (x.round() as i64 + dx, y.round() as i64 + dy);
                if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                    img.put_pixel(px as u32, py as u32, image::Rgb(colour));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg() -> Vec<u8> {
        let img =
            image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 4, y as u8 * 5, 90]));
        let mut out = Vec::new();
        image::DynamicImage::ImageRgb8(img)
            .write_to(
                &mut std::io::Cursor::new(&mut out),
                image::ImageFormat::Jpeg,
            )
            .unwrap();
        out
    }

    #[test]
    fn a_jpeg_cut_in_half_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let whole = dir.path().join("whole.jpg");
        let bytes = jpeg();
        std::fs::write(&whole, &bytes).unwrap();
        assert_eq!(load_image(&whole).unwrap().dimensions(), (64, 48));
        let half = dir.path().join("half.jpg");
        std::fs::write(&half, &bytes[..bytes.len() / 2]).unwrap();
        let err = format!("{:#}", load_image(&half).unwrap_err());
        assert!(
            err.contains("truncated") && err.contains("half.jpg"),
            "{err}"
        );
    }

    #[test]
    fn a_bad_png_is_named_once_and_a_huge_one_by_its_limit() {
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("bad.png");
        std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let err = format!("{:#}", load_image(&bad).unwrap_err());
        assert!(err.contains("bad.png"), "{err}");
        // The decoder's message appears once: no "X: X" from a chained source.
        let tail = err.rsplit(": ").next().unwrap();
        assert_eq!(err.matches(tail).count(), 1, "{err}");

        let tall = dir.path().join("tall.png");
        image::RgbImage::new(1, MAX_IMAGE_SIDE + 1)
            .save(&tall)
            .unwrap();
        let err = format!("{:#}", load_image(&tall).unwrap_err());
        assert!(err.contains("16384"), "{err}");
    }
}
