//! Prints the distribution of ground-truth grasp box sizes in synthetic scenes at a given size,
//! to choose anchor scales and ratios: `cargo run -p sketchgrasp-research --example grasp_stats -- 320 240`.

fn main() {
    let args: Vec<u32> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (w, h) = (*args.first().unwrap_or(&320), *args.get(1).unwrap_or(&240));
    let cfg = sketchgrasp_world::SceneConfig::with_size(w, h);
    let (mut ws, mut hs, mut per_scene) = (Vec::new(), Vec::new(), Vec::new());
    let t0 = std::time::Instant::now();
    for seed in 0..100 {
        let s = sketchgrasp_world::Scene::generate(&cfg, seed).expect("scene");
        let mut n = 0;
        for i in &s.instances {
            for g in &i.grasps {
                ws.push(g.w);
                hs.push(g.h);
                n += 1;
            }
        }
        per_scene.push(n);
    }
    let q = |v: &mut Vec<f32>| {
        v.sort_by(f32::total_cmp);
        let n = v.len();
        [v[0], v[n / 10], v[n / 2], v[9 * n / 10], v[n - 1]]
    };
    println!(
        "scene generation: {:.1} ms each",
        t0.elapsed().as_secs_f64() * 10.0
    );
    println!("w quantiles (0,10,50,90,100%): {:?}", q(&mut ws));
    println!("h quantiles: {:?}", q(&mut hs));
    per_scene.sort();
    println!("grasps per scene median {}", per_scene[50]);
}
