//! `sketchgrasp sketch ...`: load a sketch, encode it to Fs, or draw what the encoder sees.

use anyhow::{bail, Context, Result};
use sketchgrasp_model::config::{ModelConfig, SketchEncoderKind, TrunkConfig};
use sketchgrasp_model::Weights;
use sketchgrasp_sketch::raster::draw_graph;
use sketchgrasp_sketch::{
    load_file, preprocess, Format, GraphSketchEncoder, ImageSketchEncoder, PreprocessConfig,
    Selector, Sketch, SketchFile, StrokeGraph,
};
use std::path::{Path, PathBuf};

#[derive(clap::Subcommand)]
pub enum Command {
    /// Encode one sketch to Fs and summarise it (optionally write the features as JSON).
    Encode(EncodeArgs),
    /// Draw a sketch with the graph's nodes and edges, as the encoder sees it.
    Show(ShowArgs),
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum FormatArg {
    Auto,
    Raw,
    Simplified,
    Bin,
    Json,
}

#[derive(clap::Args)]
struct Input {
    /// A sketch file: QuickDraw .ndjson (raw or simplified), QuickDraw .bin, or stroke JSON.
    file: PathBuf,
    /// Which sketch of the file, 0-based among those that load.
    #[arg(long, default_value_t = 0, conflicts_with = "key")]
    index: usize,
    /// Select the sketch by its key (QuickDraw key_id) instead.
    #[arg(long)]
    key: Option<String>,
    /// The file's format; `simplified` also requires coordinates in 0..=255.
    #[arg(long, value_enum, default_value_t = FormatArg::Auto)]
    format: FormatArg,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum EncoderArg {
    Graph,
    Image,
}

#[derive(clap::Args)]
pub struct EncodeArgs {
    #[command(flatten)]
    input: Input,
    /// A model directory (model.toml + model.safetensors); only the sketch encoder's tensors are read.
    /// Without it, seeded random weights of the paper's layout are used.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Seed of the random weights (without --weights).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which encoder with random weights (with --weights the config decides).
    #[arg(long, value_enum, default_value_t = EncoderArg::Graph)]
    encoder: EncoderArg,
    /// Write `{"strokes", "nodes", "edges", "features"}` here.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct ShowArgs {
    #[command(flatten)]
    input: Input,
    /// Output PNG.
    #[arg(long)]
    png: PathBuf,
    /// Side of the picture in pixels.
    #[arg(long, default_value_t = 512)]
    size: usize,
    /// RDP tolerance on the 0-255 scale.
    #[arg(long, default_value_t = 2.0)]
    epsilon: f32,
    /// Node cap N_s.
    #[arg(long, default_value_t = 256)]
    max_nodes: usize,
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Encode(args) => encode(args),
        Command::Show(args) => show(args),
    }
}

fn load(input: &Input) -> Result<Sketch> {
    let format = match input.format {
        FormatArg::Auto => Format::Auto,
        FormatArg::Raw => Format::QuickDrawRaw,
        FormatArg::Simplified => Format::QuickDrawSimplified,
        FormatArg::Bin => Format::QuickDrawBin,
        FormatArg::Json => Format::StrokeJson,
    };
    let file: SketchFile = load_file(&input.file, format)?;
    report_skipped(&input.file, &file);
    let selector = match &input.key {
        Some(k) => Selector::Key(k.clone()),
        None => Selector::Index(input.index),
    };
    let Some(sketch) = file.select(&selector) else {
        bail!(
            "{}: no sketch {} among the {} that loaded",
            input.file.display(),
            match &selector {
                Selector::Index(i) => format!("at index {i}"),
                Selector::Key(k) => format!("with key {k:?}"),
            },
            file.sketches.len()
        );
    };
    println!(
        "{}: {} sketches loaded, {} skipped; using {}{}",
        input.file.display(),
        file.sketches.len(),
        file.skipped.len(),
        match &selector {
            Selector::Index(i) => format!("index {i}"),
            Selector::Key(k) => format!("key {k}"),
        },
        sketch
            .word
            .as_ref()
            .map(|w| format!(" ({w})"))
            .unwrap_or_default()
    );
    Ok(sketch.clone())
}

fn report_skipped(path: &Path, file: &SketchFile) {
    const SHOWN: usize = 5;
    for e in file.skipped.iter().take(SHOWN) {
        eprintln!("warning: {}: skipped {e}", path.display());
    }
    if file.skipped.len() > SHOWN {
        eprintln!(
            "warning: {}: ... and {} more bad records",
            path.display(),
            file.skipped.len() - SHOWN
        );
    }
}

enum Encoder {
    Graph(GraphSketchEncoder),
    Image(ImageSketchEncoder),
}

impl Encoder {
    fn encode(&self, graph: &StrokeGraph) -> Result<Vec<f32>> {
        Ok(match self {
            Encoder::Graph(e) => e.encode(graph)?,
            Encoder::Image(e) => e.encode(graph)?,
        })
    }
}

/// Builds the encoder and the preprocessing it was trained with.
fn build_encoder(args: &EncodeArgs) -> Result<(Encoder, PreprocessConfig, String)> {
    let Some(dir) = &args.weights else {
        let mut config = ModelConfig::paper();
        let channels = config.feature_channels();
        let prep = PreprocessConfig::from(&config.sketch);
        let what = format!(
            "seeded random weights (seed {}), not a trained model",
            args.seed
        );
        return Ok(match args.encoder {
            EncoderArg::Graph => (
                Encoder::Graph(GraphSketchEncoder::random(
                    &config.sketch,
                    channels,
                    args.seed,
                )),
                prep,
                format!("graph encoder, {what}"),
            ),
            EncoderArg::Image => {
                config.sketch.kind = SketchEncoderKind::Image;
                config.sketch.raster_trunk = Some(TrunkConfig::resnet18(16));
                let enc = ImageSketchEncoder::random(&config.sketch, channels, args.seed)?;
                (
                    Encoder::Image(enc),
                    prep,
                    format!(
                        "image encoder (ResNet-18 ×16 wide, {0}×{0} raster), {what}",
                        config.sketch.raster_size
                    ),
                )
            }
        });
    };
    let config = ModelConfig::load(&dir.join("model.toml"))?;
    let path = dir.join("model.safetensors");
    let mut weights = Weights::load(&path)?;
    let channels = config.feature_channels();
    let (encoder, prefix) = match config.sketch.kind {
        SketchEncoderKind::Graph => (
            Encoder::Graph(GraphSketchEncoder::new(
                &config.sketch,
                channels,
                &mut weights,
            )?),
            "sketch.",
        ),
        SketchEncoderKind::Image => (
            Encoder::Image(ImageSketchEncoder::new(
                &config.sketch,
                channels,
                &mut weights,
            )?),
            "sketch_cnn.",
        ),
    };
    let left: Vec<&str> = weights.names().filter(|n| n.starts_with(prefix)).collect();
    if !left.is_empty() {
        bail!(
            "{}: {} unexpected sketch-encoder tensor(s): {}",
            path.display(),
            left.len(),
            left.join(", ")
        );
    }
    Ok((
        encoder,
        PreprocessConfig::from(&config.sketch),
        format!("{:?} encoder from {}", config.sketch.kind, path.display()),
    ))
}

fn encode(args: EncodeArgs) -> Result<()> {
    let sketch = load(&args.input)?;
    let (encoder, prep, what) = build_encoder(&args)?;
    let graph = preprocess(&sketch, &prep).context("preprocessing the sketch")?;
    let fs = encoder.encode(&graph)?;
    println!("encoder: {what}");
    println!(
        "graph: {} strokes, {} nodes, {} edges (both directions of {} segments; ε = {}, N_s = {})",
        graph.num_strokes(),
        graph.num_nodes(),
        graph.edges.len(),
        graph.edges.len() / 2,
        prep.rdp_epsilon,
        prep.max_nodes
    );
    let n = fs.len() as f32;
    let mean = fs.iter().sum::<f32>() / n;
    let (min, max) = fs
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let norm = fs.iter().map(|v| v * v).sum::<f32>().sqrt();
    let nonzero = fs.iter().filter(|v| **v != 0.0).count();
    println!(
        "Fs: {} values, min {min:.4}, max {max:.4}, mean {mean:.4}, L2 {norm:.4}, {nonzero} non-zero",
        fs.len()
    );
    let head: Vec<String> = fs.iter().take(6).map(|v| format!("{v:.4}")).collect();
    println!("Fs[0..6]: [{}]", head.join(", "));
    if let Some(out) = &args.json {
        let doc = serde_json::json!({
            "strokes": graph.num_strokes(),
            "nodes": graph.num_nodes(),
            "edges": graph.edges.len(),
            "features": fs,
        });
        std::fs::write(out, doc.to_string() + "\n")
            .with_context(|| format!("writing {}", out.display()))?;
        println!("wrote {}", out.display());
    }
    Ok(())
}

fn show(args: ShowArgs) -> Result<()> {
    if args.size < 32 || args.size > 8192 {
        bail!("--size {} must be within 32..=8192", args.size);
    }
    let sketch = load(&args.input)?;
    let prep = PreprocessConfig {
        rdp_epsilon: args.epsilon,
        max_nodes: args.max_nodes,
    };
    let graph = preprocess(&sketch, &prep).context("preprocessing the sketch")?;
    // Every original point, in the same frame, under the graph.
    let full = preprocess(
        &sketch,
        &PreprocessConfig {
            rdp_epsilon: 0.0,
            max_nodes: usize::MAX,
        },
    )?;
    draw_graph(&full, &graph, args.size)
        .save_png(&args.png)
        .with_context(|| format!("writing {}", args.png.display()))?;
    println!(
        "drew {} points of {} strokes as {} nodes and {} segments (ε = {}, N_s = {}) into {}",
        full.num_nodes(),
        sketch.strokes.len(),
        graph.num_nodes(),
        graph.edges.len() / 2,
        args.epsilon,
        args.max_nodes,
        args.png.display()
    );
    Ok(())
}
