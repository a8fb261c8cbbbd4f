//! `sketchgrasp bench head`: the grasp head alone (fusion fold, RPN, ROI head, decode) on the paper's
//! channel counts (ResNet-50: C = 1024) with seeded random weights, a random post-ReLU Fc and a random
//! Fs, at 640×480 and 1280×720; or, with `--model DIR`, a trained model's head on its own trunk's Fc
//! of a synthetic scene, at the model's input size and twice it. Reports the median of each part,
//! and what computing the fusion literally per frame would cost (the work the fold removes).

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use sketchgrasp_detector::head::GraspHead;
use sketchgrasp_detector::linalg::matmul_nt;
use sketchgrasp_model::config::ModelConfig;
use sketchgrasp_model::ops::par_threads;
use sketchgrasp_model::{Nhwc, Tensor};
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Timed runs per size (median reported).
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Seed of the weights and inputs.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also append the results as a section to this Markdown file (`scripts/benchmarks.sh`
    /// collects them so).
    #[arg(long, value_name = "FILE.md")]
    append: Option<PathBuf>,
    /// Time a trained model directory's head instead: its config and weights, Fc from its trunk
    /// on a synthetic scene, Fs from a sketch, at its input size and at twice that size.
    #[arg(long)]
    model: Option<PathBuf>,
}

const PARTS: [&str; 8] = [
    "fold (per sketch)",
    "RPN conv 3×3 + 1×1 heads",
    "proposals + NMS",
    "ROI reduce 1×1 (folded)",
    "ROI Align",
    "head FCs",
    "decode",
    "per frame (all but fold)",
];

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Medians of one size: each part's time, the literal fusion GEMM, the proposals kept.
struct Row {
    width: usize,
    height: usize,
    parts: Vec<f64>,
    literal: f64,
    proposals: usize,
}

/// Times every part of `head` on `fc` (`1 × h × w × C`) and `fs`: one warm-up, then `runs` runs.
fn time_parts(head: &GraspHead, fc: &Tensor, fs: &[f32], args: &Args) -> Result<Row> {
    let par = par_threads(args.threads);
    let s = fc.shape();
    let (h, w, c) = (s.h, s.w, s.c);
    let mut times = vec![Vec::new(); PARTS.len()];
    let mut literal = Vec::new();
    let mut n_props = 0;
    for run in 0..=args.runs {
        let t = Instant::now();
        let q = head.fold_query(fs)?;
        let fold = ms(t);
        let t0 = Instant::now();
        let t = Instant::now();
        let maps = head.rpn_forward(fc.view(), &q)?;
        let rpn = ms(t);
        let t = Instant::now();
        let props = head.proposals(&maps);
        let prop = ms(t);
        let t = Instant::now();
        let reduced = head.roi_reduce(fc.view(), &q)?;
        let reduce = ms(t);
        let t = Instant::now();
        let feats = head.roi_align(&reduced, h, w, &props.boxes)?;
        let align = ms(t);
        let t = Instant::now();
        let roi = head.roi_predict(&feats, props.boxes.len());
        let fcs = ms(t);
        let t = Instant::now();
        let grasps = head.decode(&props, &roi, h, w, 10);
        let dec = ms(t);
        let total = ms(t0);
        std::hint::black_box(&grasps);
        n_props = props.boxes.len();
        // The literal fusion F = W·[Fc ⊙ Fs ; Fc] as one GEMM, the cost the fold avoids.
        let mut cat = vec![0.0f32; h * w * 2 * c];
        for (dst, src) in cat.chunks_exact_mut(2 * c).zip(fc.data().chunks_exact(c)) {
            for i in 0..c {
                dst[i] = src[i] * fs[i];
                dst[c + i] = src[i];
            }
        }
        let fusion_w: Vec<f32> = (0..c * 2 * c).map(|i| (i % 7) as f32 * 1e-3).collect();
        let t_gemm = Instant::now();
        let mut f = vec![0.0f32; h * w * c];
        matmul_nt(&mut f, &cat, &fusion_w, h * w, 2 * c, c, false, par);
        std::hint::black_box(&f);
        let lit = ms(t_gemm);
        if run == 0 {
            continue; // warm-up
        }
        for (k, v) in [fold, rpn, prop, reduce, align, fcs, dec, total]
            .into_iter()
            .enumerate()
        {
            times[k].push(v);
        }
        literal.push(lit);
    }
    let stride = head.config().trunk.stride();
    Ok(Row {
        width: w * stride,
        height: h * stride,
        parts: times.iter_mut().map(|v| median(v)).collect(),
        literal: median(&mut literal),
        proposals: n_props,
    })
}

/// The paper's channel counts with seeded random weights, random post-ReLU Fc and Fs.
fn paper_rows(args: &Args) -> Result<Vec<Row>> {
    let par = par_threads(args.threads);
    let cfg = ModelConfig::paper();
    let c = cfg.feature_channels();
    eprintln!(
        "building the head (C = {c}, random weights, seed {})",
        args.seed
    );
    let head = GraspHead::random(&cfg, args.seed)?.with_parallelism(par);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let fs: Vec<f32> = (0..c).map(|_| rng.random_range(0.0..1.0)).collect();
    let stride = cfg.trunk.stride();
    let mut rows = Vec::new();
    for (width, height) in [(640usize, 480usize), (1280, 720)] {
        let (h, w) = (height / stride, width / stride);
        let fc_data: Vec<f32> = (0..h * w * c)
            .map(|_| rng.random_range(-1.0f32..1.0).max(0.0))
            .collect();
        let fc = Tensor::from_vec(Nhwc::new(1, h, w, c), fc_data)?;
        rows.push(time_parts(&head, &fc, &fs, args)?);
    }
    Ok(rows)
}

/// A trained model: Fc from its trunk on a synthetic scene, Fs of a testA sketch of the scene's
/// first object, at the model's input size and twice it.
fn model_rows(args: &Args, dir: &std::path::Path) -> Result<Vec<Row>> {
    use sketchgrasp_sketch::{Sketch, Stroke};
    use sketchgrasp_world::{generate_sketch, Scene, SceneConfig, SketchSplit};
    let par = par_threads(args.threads);
    let net = sketchgrasp_detector::Network::load(dir)
        .with_context(|| format!("loading the model in {}", dir.display()))?
        .with_parallelism(par);
    if net.views() > 1 {
        eprintln!(
            "note: {} runs {} views per frame (inference.mirror); the parts below are one view's, \
             and the detector runs them once per view",
            dir.display(),
            net.views()
        );
    }
    let input = &net.config().input;
    let (w0, h0) = (input.width, input.height);
    let mut rows = Vec::new();
    for (width, height) in [(w0, h0), (2 * w0, 2 * h0)] {
        let scene = Scene::generate(
            &SceneConfig::with_size(width as u32, height as u32),
            args.seed,
        )?;
        let fc = net.encode_image(&scene.rgb, width, height)?;
        let category = scene
            .instances
            .first()
            .context("the synthetic scene has no object")?
            .category;
        let strokes = generate_sketch(category, SketchSplit::TestA, 0);
        let sketch = Sketch::new(strokes.into_iter().map(Stroke::new).collect());
        let fs = net.encode_sketch(&sketch)?;
        rows.push(time_parts(net.head(), &fc, &fs, args)?);
    }
    Ok(rows)
}

pub fn run(args: Args) -> Result<()> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let rows = match &args.model {
        None => paper_rows(&args)?,
        Some(dir) => model_rows(&args, dir)?,
    };

    let mut table = String::new();
    let (a, b) = (&rows[0], &rows[1]);
    table.push_str(&format!(
        "| part | {}×{} ms | {}×{} ms |\n|---|---|---|\n",
        a.width, a.height, b.width, b.height
    ));
    for (k, name) in PARTS.iter().enumerate() {
        table.push_str(&format!(
            "| {name} | {:.1} | {:.1} |\n",
            a.parts[k], b.parts[k]
        ));
    }
    table.push_str(&format!(
        "| literal fusion GEMM (avoided by the fold) | {:.1} | {:.1} |\n",
        a.literal, b.literal
    ));
    table.push_str(&format!(
        "| proposals kept | {} | {} |\n",
        a.proposals, b.proposals
    ));
    println!("{table}");

    if let Some(append) = &args.append {
        let threads = if args.threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            args.threads
        };
        let what = match &args.model {
            None => "C = 1024, M = 512, light head R = 256, F = 1024, 300 proposals max; random weights"
                .to_string(),
            Some(dir) => format!(
                "the trained model in `{}`; Fc from its trunk on synthetic scene {}, Fs of a testA sketch",
                dir.display(),
                args.seed
            ),
        };
        let model_arg = args
            .model
            .as_ref()
            .map(|d| format!(" --model {}", d.display()))
            .unwrap_or_default();
        let section = format!(
            "\n## Grasp head (fusion fold, RPN, ROI head, decode)\n\n\
             `sketchgrasp bench head{model_arg} --runs {} --threads {} --seed {}` (release build; {what}; \
             {threads} thread{}; medians of {} runs after one warm-up). The fold runs once per sketch; \
             the other rows once per frame.\n\n{table}",
            args.runs,
            args.threads,
            args.seed,
            if threads == 1 { "" } else { "s" },
            args.runs
        );
        if let Some(dir) = append.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(append)
            .with_context(|| format!("opening {}", append.display()))?;
        file.write_all(section.as_bytes())
            .with_context(|| format!("appending to {}", append.display()))?;
        eprintln!("appended to {}", append.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trained_model_is_timed_at_its_input_size_and_twice_it() {
        let model = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default");
        let argv = ["head", "--model", model, "--runs", "1", "--threads", "1"];
        let args: Args = crate::tests::parse_args(&argv).unwrap();
        let rows = model_rows(&args, args.model.as_deref().unwrap()).unwrap();
        let cfg = ModelConfig::load(&std::path::Path::new(model).join("model.toml")).unwrap();
        let (w, h) = (cfg.input.width, cfg.input.height);
        let sizes: Vec<_> = rows.iter().map(|r| (r.width, r.height)).collect();
        assert_eq!(sizes, [(w, h), (2 * w, 2 * h)]);
        for r in &rows {
            assert!(r.proposals > 0 && r.proposals <= cfg.rpn.post_nms_top_n);
            assert_eq!(r.parts.len(), PARTS.len());
            // The per-frame total spans the parts after the fold.
            let parts: f64 = r.parts[1..PARTS.len() - 1].iter().sum();
            assert!(r.parts[PARTS.len() - 1] >= parts * 0.999, "{:?}", r.parts);
        }
    }
}
