//! Diagnostic: how well Fc names the object category, cell by cell (a linear probe's input).
//!
//! Generates `SCENES` synthetic scenes at 320×240 from `SEED` on, runs the model's image encoder,
//! and writes one record per Fc cell to `OUT`: the category index under the cell's centre pixel
//! (−1 for the table) as i32, the scene index as i32, then the cell's C channels as f32, all
//! little-endian. `research/fc_probe.py` fits and scores the probe.
//!
//! `cargo run --release -p sketchgrasp-research --example fc_probe -- MODEL_DIR SCENES SEED OUT`

use anyhow::Context;
use std::io::Write;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dir, scenes, seed, out] = args.as_slice() else {
        anyhow::bail!("usage: fc_probe MODEL_DIR SCENES SEED OUT");
    };
    let scenes: u64 = scenes.parse().context("SCENES must be a count")?;
    let seed: u64 = seed.parse().context("SEED must be an integer")?;
    let net = sketchgrasp_detector::Network::load(std::path::Path::new(dir))
        .with_context(|| format!("loading the model in {dir}"))?;
    let (w, h) = (320usize, 240usize);
    let cfg = sketchgrasp_world::SceneConfig::with_size(w as u32, h as u32);
    let file = std::fs::File::create(out).with_context(|| format!("creating {out}"))?;
    let mut f = std::io::BufWriter::new(file);
    let mut grid = (0, 0);
    for s in 0..scenes {
        let scene = sketchgrasp_world::Scene::generate(&cfg, seed + s)?;
        let (fc, _) = net.encode_frame_single(&scene.rgb, w, h)?;
        let shape = fc.shape();
        let stride = w / shape.w;
        grid = (shape.h, shape.w);
        for y in 0..shape.h {
            for x in 0..shape.w {
                let (px, py) = (x * stride + stride / 2, y * stride + stride / 2);
                let category = match scene.instance_mask[py * w + px] as usize {
                    0 => -1,
                    m => scene.instances[m - 1].category.index() as i32,
                };
                f.write_all(&category.to_le_bytes())?;
                f.write_all(&(s as i32).to_le_bytes())?;
                let o = (y * shape.w + x) * shape.c;
                for v in &fc.data()[o..o + shape.c] {
                    f.write_all(&v.to_le_bytes())?;
                }
            }
        }
    }
    f.flush()?;
    println!(
        "{scenes} scenes, Fc {}x{} (--grid), {} channels per cell",
        grid.0,
        grid.1,
        net.config().trunk.out_channels()
    );
    Ok(())
}
