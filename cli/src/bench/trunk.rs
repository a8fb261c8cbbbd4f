//! `sketchgrasp bench trunk`: the ResNet-50 trunk (conv1..layer3), our forward pass against ONNX
//! Runtime on the same weights and input, interleaved in one run (ours, ORT, ours, ORT, ...) so that
//! load from other processes hits both alike. Reports medians after a warm-up.
//!
//! With `--vs ort` the weights go to a temporary safetensors file and the input to raw f32;
//! `scripts/ort_trunk.py` (run with the Python of `scripts/python-env.sh`) builds the ONNX graph from
//! them, answers timed runs over stdin/stdout and writes its output back for the comparison.
//!
//! Besides wall time both sides report CPU time per run (`ours_cpu_ms`, `ort_cpu_ms`, `cpu_ratio`):
//! on a shared machine it is the steadier measure of the work each side does.

use anyhow::{bail, Context, Result};
use sketchgrasp_model::config::TrunkConfig;
use sketchgrasp_model::ops::{par_threads, ConvAlgo};
use sketchgrasp_model::{normalize_imagenet_rgb8, save_named, Nhwc, Tensor, Trunk, Weights};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Input height in pixels.
    #[arg(long, default_value_t = 480)]
    height: usize,
    /// Input width in pixels.
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Threads for ours and for ONNX Runtime (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Trunk weights (torchvision names); seeded random weights when absent.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Seed of the random weights and input.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Compare against this peer (only `ort`).
    #[arg(long, value_parser = ["ort"])]
    vs: Option<String>,
    /// Timed runs (median reported); at least 5.
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Untimed warm-up runs.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Write the results as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    if args.runs < 5 {
        bail!("--runs must be at least 5 (got {})", args.runs);
    }
    let threads = if args.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        args.threads
    };
    let config = TrunkConfig::resnet50();
    let tensors = match &args.weights {
        Some(path) => {
            let w = Weights::load(path)?;
            let names: Vec<String> = w.names().map(str::to_string).collect();
            let mut out = Vec::new();
            let mut w2 = w.clone();
            for n in names {
                let shape = w.shape(&n).expect("listed").to_vec();
                let data = w2.take(&n, &shape)?;
                out.push(sketchgrasp_model::NamedTensor::new(n, shape, data));
            }
            out
        }
        None => Trunk::random_weights(&config, args.seed),
    };
    let build = || -> Result<Trunk> {
        let mut w = Weights::from_tensors("trunk weights", tensors.clone())?;
        let trunk = Trunk::new(&config, &mut w, "")?;
        w.finish()?;
        Ok(trunk)
    };
    let trunk = build()?;
    // The same weights with the 3×3 convolutions by im2col + GEMM: what Winograd gains.
    let im2col = build()?.with_conv3x3(ConvAlgo::Im2col)?;
    // And with every GEMM on faer instead of the packed kernels: what those gain.
    let on_faer = build()?.with_faer_gemm();

    let shape = Nhwc::new(1, args.height, args.width, 3);
    let out_shape = trunk.output_shape(shape)?;
    let gmacs = trunk.macs(shape)? as f64 / 1e9;
    let input = random_image(args.height, args.width, args.seed)?;
    let par = par_threads(threads);
    eprintln!(
        "trunk ResNet-50 conv1..layer3, input {shape}, output {out_shape}, {gmacs:.2} GMAC, {threads} thread(s)"
    );

    let mut ort = match args.vs.as_deref() {
        Some("ort") => Some(OrtPeer::start(&tensors, &input, threads, args.warmup)?),
        _ => None,
    };
    let mut out = Tensor::zeros(out_shape);
    let mut out_im2col = Tensor::zeros(out_shape);
    let mut out_faer = Tensor::zeros(out_shape);
    for _ in 0..args.warmup {
        trunk.forward_into(input.view(), out.view_mut(), par)?;
        im2col.forward_into(input.view(), out_im2col.view_mut(), par)?;
        on_faer.forward_into(input.view(), out_faer.view_mut(), par)?;
    }
    let (mut ours_im2col, mut ours_faer) = (Vec::new(), Vec::new());
    let (mut ours, mut theirs) = (Vec::new(), Vec::new());
    let (mut ours_cpu, mut theirs_cpu) = (Vec::new(), Vec::new());
    for i in 0..args.runs {
        settle();
        let (t0, c0) = (Instant::now(), cpu_time_ms());
        trunk.forward_into(input.view(), out.view_mut(), par)?;
        ours.push(t0.elapsed().as_secs_f64() * 1e3);
        ours_cpu.push(cpu_time_ms() - c0);
        settle();
        let t0 = Instant::now();
        im2col.forward_into(input.view(), out_im2col.view_mut(), par)?;
        ours_im2col.push(t0.elapsed().as_secs_f64() * 1e3);
        settle();
        let t0 = Instant::now();
        on_faer.forward_into(input.view(), out_faer.view_mut(), par)?;
        ours_faer.push(t0.elapsed().as_secs_f64() * 1e3);
        if let Some(p) = ort.as_mut() {
            settle();
            let (wall, cpu) = p.run_once()?;
            theirs.push(wall);
            theirs_cpu.push(cpu);
        }
        eprintln!(
            "run {}: ours {:.1} ms (3×3 by im2col {:.1} ms, GEMMs on faer {:.1} ms){}",
            i + 1,
            ours[i],
            ours_im2col[i],
            ours_faer[i],
            theirs
                .get(i)
                .map_or(String::new(), |t| format!(", ort {t:.1} ms"))
        );
    }
    let ours_ms = median(&ours);
    let im2col_ms = median(&ours_im2col);
    let faer_ms = median(&ours_faer);
    let mut report = serde_json::json!({
        "model": "resnet50 conv1..layer3",
        "height": args.height,
        "width": args.width,
        "threads": threads,
        "runs": args.runs,
        "weights": args.weights.as_ref().map_or("random".to_string(), |p| p.display().to_string()),
        "gmacs": gmacs,
        "ours_ms": ours_ms,
        "ours_ms_all": ours,
        "ours_gflops": 2.0 * gmacs / (ours_ms / 1e3),
        "ours_cpu_ms": median(&ours_cpu),
        "ours_im2col_ms": im2col_ms,
        "winograd_speedup": im2col_ms / ours_ms,
        "winograd_vs_im2col_max_rel_err": max_rel_err(out.data(), out_im2col.data()),
        "packed_gemm": trunk.packed_gemm(),
        "ours_faer_gemm_ms": faer_ms,
        "packed_gemm_speedup": faer_ms / ours_ms,
        "packed_vs_faer_max_rel_err": max_rel_err(out.data(), out_faer.data()),
    });
    if let Some(p) = ort {
        let ort_out = p.finish(out_shape)?;
        let ort_ms = median(&theirs);
        let scale = ort_out.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let err = max_rel_err(out.data(), &ort_out);
        let o = report.as_object_mut().expect("object");
        o.insert("ort_ms".into(), ort_ms.into());
        o.insert("ort_ms_all".into(), theirs.into());
        o.insert("ort_gflops".into(), (2.0 * gmacs / (ort_ms / 1e3)).into());
        o.insert("ratio".into(), (ours_ms / ort_ms).into());
        let (a, b) = (median(&ours_cpu), median(&theirs_cpu));
        o.insert("ort_cpu_ms".into(), b.into());
        o.insert("cpu_ratio".into(), (a / b).into());
        o.insert("max_rel_err".into(), err.into());
        o.insert("max_abs_ort".into(), (scale as f64).into());
    }
    let text = serde_json::to_string_pretty(&report)?;
    println!("{text}");
    if let Some(path) = &args.json {
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// A pause before each timed run: the previous run's worker threads (ORT's spin after a run by
/// default, rayon's briefly) would otherwise still hold cores while the next one starts. Without
/// it our 2-thread run at 640×480 read 204 ms before the first ORT run and 223-250 ms after.
fn settle() {
    std::thread::sleep(std::time::Duration::from_millis(200));
}

/// `max |a − b| / max |b|`.
fn max_rel_err(a: &[f32], b: &[f32]) -> f64 {
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    (diff / scale.max(f32::MIN_POSITIVE)) as f64
}

/// CPU time of all this process's threads, in ms (Linux schedstat, ns resolution); 0 elsewhere.
/// Unlike wall time it barely moves when other processes share the cores.
fn cpu_time_ms() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0.0;
    };
    let mut ns = 0u64;
    for t in tasks.flatten() {
        if let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) {
            ns += s
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        }
    }
    ns as f64 / 1e6
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// A seeded RGB8 image (smooth gradients plus noise, like a camera frame), ImageNet-normalised.
fn random_image(h: usize, w: usize, seed: u64) -> Result<Tensor> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut rgb = Vec::with_capacity(h * w * 3);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                // xorshift64: cheap, deterministic noise.
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let noise = (state >> 56) as f32 / 255.0;
                let base = ((x * (c + 1) + y * (3 - c)) % 256) as f32 / 255.0;
                rgb.push(((0.7 * base + 0.3 * noise) * 255.0) as u8);
            }
        }
    }
    Ok(normalize_imagenet_rgb8(&rgb, h, w)?)
}

/// The ONNX Runtime side: a Python process answering timed runs.
struct OrtPeer {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    dir: PathBuf,
}

impl OrtPeer {
    fn start(
        tensors: &[sketchgrasp_model::NamedTensor],
        input: &Tensor,
        threads: usize,
        warmup: usize,
    ) -> Result<Self> {
        let root = repo_root()?;
        let env = Command::new(root.join("scripts/python-env.sh"))
            .stderr(Stdio::inherit())
            .output()
            .context("running scripts/python-env.sh")?;
        if !env.status.success() {
            bail!("scripts/python-env.sh failed ({})", env.status);
        }
        let python = String::from_utf8(env.stdout)?.trim().to_string();
        let dir =
            std::env::temp_dir().join(format!("sketchgrasp-bench-trunk-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        save_named(&dir.join("weights.safetensors"), tensors)?;
        let bytes: Vec<u8> = input.data().iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(dir.join("input.f32"), bytes)?;
        let s = input.shape();
        let mut child = Command::new(&python)
            .arg(root.join("scripts/ort_trunk.py"))
            .arg("--weights")
            .arg(dir.join("weights.safetensors"))
            .arg("--input")
            .arg(dir.join("input.f32"))
            .arg("--shape")
            .arg(format!("{},{},{},{}", s.n, s.h, s.w, s.c))
            .arg("--threads")
            .arg(threads.to_string())
            .arg("--warmup")
            .arg(warmup.to_string())
            .arg("--output")
            .arg(dir.join("output.f32"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting {python} scripts/ort_trunk.py"))?;
        let stdin = child.stdin.take().context("ORT stdin")?;
        let stdout = BufReader::new(child.stdout.take().context("ORT stdout")?);
        let mut peer = Self {
            child,
            stdin,
            stdout,
            dir,
        };
        let line = peer.read_line()?;
        if !line.starts_with("ready") {
            bail!("ONNX Runtime peer did not start: {line:?}");
        }
        Ok(peer)
    }

    fn read_line(&mut self) -> Result<String> {
        let mut line = String::new();
        if self.stdout.read_line(&mut line)? == 0 {
            bail!("the ONNX Runtime peer exited early (see its messages above)");
        }
        Ok(line.trim().to_string())
    }

    /// One timed run: (wall ms, CPU ms of the peer's process).
    fn run_once(&mut self) -> Result<(f64, f64)> {
        writeln!(self.stdin, "run")?;
        self.stdin.flush()?;
        let line = self.read_line()?;
        let parsed = line.strip_prefix("ms ").and_then(|v| {
            let mut it = v.split_whitespace().map(|x| x.parse::<f64>().ok());
            Some((it.next()??, it.next()??))
        });
        parsed.with_context(|| format!("unexpected answer from the ONNX Runtime peer: {line:?}"))
    }

    fn finish(mut self, shape: Nhwc) -> Result<Vec<f32>> {
        writeln!(self.stdin, "quit")?;
        self.stdin.flush()?;
        let status = self.child.wait()?;
        if !status.success() {
            bail!("the ONNX Runtime peer failed ({status})");
        }
        let path = self.dir.join("output.f32");
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        if bytes.len() != shape.len() * 4 {
            bail!(
                "ONNX Runtime output has {} values, expected {} ({shape})",
                bytes.len() / 4,
                shape.len()
            );
        }
        let _ = std::fs::remove_dir_all(&self.dir);
        Ok(bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    }
}

/// The repository root: the first ancestor of the working directory holding
/// `scripts/ort_trunk.py`, else the one this binary was built from.
fn repo_root() -> Result<PathBuf> {
    let cwd = std::env::current_dir()?;
    for dir in cwd.ancestors() {
        if dir.join("scripts/ort_trunk.py").is_file() {
            return Ok(dir.to_path_buf());
        }
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    if built.join("scripts/ort_trunk.py").is_file() {
        return Ok(built);
    }
    bail!("cannot find scripts/ort_trunk.py: run from inside the repository")
}
