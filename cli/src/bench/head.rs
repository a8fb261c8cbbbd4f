//! `sketchgrasp bench head`: the grasp head alone (fusion fold, RPN, ROI head, decode) on the paper's
//! channel counts (ResNet-50: C = 1024) with seeded random weights, a random post-ReLU Fc and a random
//! Fs, at 640×480 and 1280×720. Reports the median of each part, and what computing the fusion
//! literally per frame would cost (the work the fold removes).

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
    /// Append the results as a section to this Markdown file.
    #[arg(long, default_value = "docs/benchmarks.md")]
    append: PathBuf,
    /// Do not write the Markdown section.
    #[arg(long)]
    no_append: bool,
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

pub fn run(args: Args) -> Result<()> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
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

    let mut rows = Vec::new();
    for (width, height) in [(640usize, 480usize), (1280, 720)] {
        let (h, w) = (height / 16, width / 16);
        let fc_data: Vec<f32> = (0..h * w * c)
            .map(|_| rng.random_range(-1.0f32..1.0).max(0.0))
            .collect();
        let fc = Tensor::from_vec(Nhwc::new(1, h, w, c), fc_data)?;
        let mut times = vec![Vec::new(); PARTS.len()];
        let mut literal = Vec::new();
        let mut n_props = 0;
        for run in 0..=args.runs {
            let t = Instant::now();
            let q = head.fold_query(&fs)?;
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
        let med: Vec<f64> = times.iter_mut().map(|v| median(v)).collect();
        rows.push((width, height, med, median(&mut literal), n_props));
    }

    let mut table = String::new();
    table.push_str("| part | 640×480 ms | 1280×720 ms |\n|---|---|---|\n");
    for (k, name) in PARTS.iter().enumerate() {
        table.push_str(&format!(
            "| {name} | {:.1} | {:.1} |\n",
            rows[0].2[k], rows[1].2[k]
        ));
    }
    table.push_str(&format!(
        "| literal fusion GEMM (avoided by the fold) | {:.1} | {:.1} |\n",
        rows[0].3, rows[1].3
    ));
    table.push_str(&format!(
        "| proposals kept | {} | {} |\n",
        rows[0].4, rows[1].4
    ));
    println!("{table}");

    if !args.no_append {
        let threads = if args.threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            args.threads
        };
        let section = format!(
            "\n## Grasp head (fusion fold, RPN, ROI head, decode)\n\n\
             `sketchgrasp bench head --runs {} --threads {} --seed {}` (release build; C = 1024, M = 512, \
             light head R = 256, F = 1024, 300 proposals max; random weights; {} threads; medians of {} runs \
             after one warm-up). The fold runs once per sketch; the other rows once per frame.\n\n{table}",
            args.runs, args.threads, args.seed, threads, args.runs
        );
        if let Some(dir) = args.append.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&args.append)
            .with_context(|| format!("opening {}", args.append.display()))?;
        file.write_all(section.as_bytes())
            .with_context(|| format!("appending to {}", args.append.display()))?;
        eprintln!("appended to {}", args.append.display());
    }
    Ok(())
}
