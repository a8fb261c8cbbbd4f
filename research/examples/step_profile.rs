//! Where a training step's time goes, on one synthetic scene:
//! `cargo run -p sketchgrasp-research --example step_profile -- models/default/model.toml`.

use rand::SeedableRng;
use sketchgrasp_train::data::DataSource;
use sketchgrasp_train::net::Network;
use sketchgrasp_train::trainer::{scene_loss, Sgd, TrainConfig};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .unwrap_or("models/default/model.toml".into());
    let config = sketchgrasp_model::config::ModelConfig::load(std::path::Path::new(&path))?;
    let net = Network::new(&config, 0)?;
    let mut src = sketchgrasp_train::world_data::WorldSource::new(
        sketchgrasp_world::SceneConfig::with_size(
            config.input.width as u32,
            config.input.height as u32,
        ),
        1,
        None,
        &config.sketch,
    );
    let cfg = TrainConfig::default();
    let mut sgd = Sgd::new();
    for it in 0..4 {
        let t = Instant::now();
        let sample = src.sample(it)?;
        let t_data = t.elapsed();
        let img = net.image_tensor(&sample.rgb, sample.height, sample.width)?;
        let t1 = Instant::now();
        let fc = net.trunk(&img, true)?;
        let t_trunk = t1.elapsed();
        let t2 = Instant::now();
        let g = fc.sum_all()?.backward()?;
        let t_trunk_bw = t2.elapsed();
        drop(g);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(it);
        let t3 = Instant::now();
        let (loss, _) = scene_loss(&net, &sample, &[], &cfg, &mut rng)?;
        let t_fwd = t3.elapsed();
        let t4 = Instant::now();
        let grads = loss.backward()?;
        let t_bw = t4.elapsed();
        let t5 = Instant::now();
        sgd.step(&net.params.vars, &grads, &cfg, 0.001)?;
        let t_sgd = t5.elapsed();
        println!(
            "data {:?} trunk fwd {:?} trunk bwd {:?} | loss fwd {:?} bwd {:?} sgd {:?} ({} queries)",
            t_data, t_trunk, t_trunk_bw, t_fwd, t_bw, t_sgd, sample.queries.len()
        );
    }
    Ok(())
}
