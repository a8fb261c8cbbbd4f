//! Renders scenes to PNGs with their ground-truth grasps, and times generation:
//! `cargo run --release -p sketchgrasp-world --example scene_png -- OUT_DIR [WIDTH HEIGHT N]`.

use sketchgrasp_world::{draw, Scene, SceneConfig};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(1).ok_or("usage: scene_png OUT_DIR [W H N]")?);
    let w: u32 = args.get(2).map_or(Ok(640), |s| s.parse())?;
    let h: u32 = args.get(3).map_or(Ok(480), |s| s.parse())?;
    let n: u64 = args.get(4).map_or(Ok(8), |s| s.parse())?;
    std::fs::create_dir_all(&out)?;
    let cfg = SceneConfig::with_size(w, h);
    let start = Instant::now();
    let scenes: Vec<Scene> = (0..n)
        .map(|s| Scene::generate(&cfg, s))
        .collect::<Result<_, _>>()?;
    let ms = start.elapsed().as_secs_f64() * 1e3 / n as f64;
    println!("{w}x{h}: {ms:.2} ms per scene over {n} scenes");
    for s in scenes.iter().take(8) {
        let mut img = draw::to_image(&s.rgb, s.width, s.height).ok_or("bad buffer")?;
        for inst in &s.instances {
            for g in &inst.grasps {
                draw::grasp(&mut img, g);
            }
        }
        img.save(out.join(format!("scene_{}.png", s.seed)))?;
        let depth = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(
            s.width,
            s.height,
            s.depth_mm
                .iter()
                .map(|&d| d.saturating_sub(400) * 80)
                .collect::<Vec<u16>>(),
        )
        .ok_or("bad depth")?;
        depth.save(out.join(format!("depth_{}.png", s.seed)))?;
        let cats: Vec<String> = s
            .instances
            .iter()
            .map(|i| format!("{}({})", i.category, i.grasps.len()))
            .collect();
        println!("seed {}: {}", s.seed, cats.join(" "));
    }
    Ok(())
}
