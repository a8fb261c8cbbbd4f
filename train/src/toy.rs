//! A tiny stand-in world for tests and smoke runs (`--data toy:SEED`): flat-coloured bars on a grey
//! table, one colour per category, each sketched as a regular polygon with as many corners as its
//! category index + 3, and grasped across its short side. It exercises the whole loop (sketch
//! conditioning included: two bars of different categories share a scene) in milliseconds.

use crate::data::{DataSource, Query, Sample};
use crate::error::Result;
use crate::graph::SketchGraph;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sketchgrasp_model::grasp::Grasp;

pub const TOY_CATEGORIES: usize = 3;
const COLOURS: [[f32; 3]; TOY_CATEGORIES] = [[0.9, 0.2, 0.1], [0.1, 0.8, 0.2], [0.2, 0.3, 0.9]];

pub struct ToySource {
    pub width: usize,
    pub height: usize,
    pub seed: u64,
}

/// The sketch of toy category `c`: a polygon with `c + 3` corners, jittered by `rng`.
pub fn toy_sketch(c: usize, rng: &mut impl Rng) -> SketchGraph {
    let k = c + 3;
    let phase: f32 = rng.random::<f32>() * 0.3;
    let pts: Vec<[f32; 2]> = (0..=k)
        .map(|i| {
            let a = phase + std::f32::consts::TAU * i as f32 / k as f32;
            let r = 100.0 + 10.0 * rng.random::<f32>();
            [128.0 + r * a.cos(), 128.0 + r * a.sin()]
        })
        .collect();
    SketchGraph::from_strokes(&[pts], 2.0, 256).expect("a polygon is a valid sketch")
}

impl ToySource {
    pub fn scene(&self, index: u64) -> (Sample, Vec<usize>) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_mul(1_000_003) ^ index);
        let (w, h) = (self.width, self.height);
        let mut rgb = vec![0.5f32; w * h * 3];
        let first = rng.random_range(0..TOY_CATEGORIES);
        let cats = [
            first,
            (first + 1 + rng.random_range(0..TOY_CATEGORIES - 1)) % TOY_CATEGORIES,
        ];
        let mut queries = Vec::new();
        for (slot, &c) in cats.iter().enumerate() {
            // Two vertical bars, one in each half of the image.
            let bw = 8.0 + rng.random::<f32>() * 8.0;
            let bh = h as f32 * 0.5;
            let cx = (slot as f32 + 0.5) * w as f32 / 2.0 + (rng.random::<f32>() - 0.5) * 8.0;
            let cy = h as f32 / 2.0;
            for y in (cy - bh / 2.0) as usize..(cy + bh / 2.0) as usize {
                for x in (cx - bw / 2.0) as usize..(cx + bw / 2.0) as usize {
                    rgb[(y * w + x) * 3..][..3].copy_from_slice(&COLOURS[c]);
                }
            }
            let grasps = (0..3)
                .map(|i| Grasp {
                    x: cx,
                    y: cy + (i as f32 - 1.0) * bh / 4.0,
                    w: bw + 8.0,
                    h: 8.0,
                    theta_deg: 0.0,
                    score: 1.0,
                })
                .collect();
            queries.push(Query {
                graph: toy_sketch(c, &mut rng),
                grasps,
            });
        }
        (
            Sample {
                width: w,
                height: h,
                rgb,
                queries,
                labels: Vec::new(),
            },
            cats.to_vec(),
        )
    }
}

impl DataSource for ToySource {
    fn sample(&mut self, iteration: u64) -> Result<Sample> {
        Ok(self.scene(iteration).0)
    }
}
