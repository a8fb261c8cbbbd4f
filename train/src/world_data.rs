//! Training and evaluation data from the synthetic world, generated on the fly from a seed
//! (`--data synthetic:SEED`): scene `i` of a run is `Scene::generate(config, mix(SEED, i))`, its
//! queries are the categories present in it (in a seeded random order), each drawn as a train-split
//! sketch, preprocessed by `sketchgrasp-sketch` exactly as the runtime does. With
//! `sketches_per_class = K` (the paper's few-shot setting) only sketch indices `0..K` of each
//! category are ever used.
//!
//! Evaluation scenes come from a disjoint seed domain (bit 40 set), with testA / testB sketches.

use crate::data::{DataSource, Query, Sample};
use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sketchgrasp_model::config::SketchEncoderConfig;
use sketchgrasp_sketch::{PreprocessConfig, Sketch, Stroke};
use sketchgrasp_world::{generate_sketch, Category, Scene, SceneConfig, SketchSplit};

/// Seeds of evaluation scenes live here, never reached by training scenes.
const EVAL_DOMAIN: u64 = 1 << 40;

pub struct WorldSource {
    pub scene: SceneConfig,
    pub seed: u64,
    pub sketches_per_class: Option<u64>,
    pub preprocess: PreprocessConfig,
}

/// The stroke graph of world sketch `(category, split, index)`, via the runtime's preprocessing.
pub fn sketch_graph(
    category: Category,
    split: SketchSplit,
    index: u64,
    pre: &PreprocessConfig,
) -> Result<SketchGraph> {
    let strokes = generate_sketch(category, split, index);
    let sketch = Sketch::new(strokes.into_iter().map(Stroke::new).collect());
    crate::dataset_data::graph_of(&sketch, pre).map_err(|e| {
        TrainError::Data(format!(
            "sketch {} {} #{index}: {e}",
            category.name(),
            split.name()
        ))
    })
}

/// A scene and one query per category present (that has grasps), with `split` sketches.
pub fn scene_sample(
    scene: &Scene,
    split: SketchSplit,
    rng: &mut ChaCha8Rng,
    sketch_index: &mut dyn FnMut(&mut ChaCha8Rng) -> u64,
    pre: &PreprocessConfig,
) -> Result<(Sample, Vec<Category>)> {
    let mut cats: Vec<Category> = Vec::new();
    for inst in &scene.instances {
        if !inst.grasps.is_empty() && !cats.contains(&inst.category) {
            cats.push(inst.category);
        }
    }
    cats.shuffle(rng);
    let mut queries = Vec::new();
    for &c in &cats {
        let idx = sketch_index(rng);
        let grasps = scene
            .instances_of(c)
            .flat_map(|i| i.grasps.iter().copied())
            .collect();
        queries.push(Query {
            graph: sketch_graph(c, split, idx, pre)?,
            grasps,
        });
    }
    let sample = Sample {
        width: scene.width as usize,
        height: scene.height as usize,
        rgb: scene.rgb.iter().map(|&v| v as f32 / 255.0).collect(),
        queries,
        labels: scene
            .instance_mask
            .iter()
            .map(|&m| match m {
                0 => 0,
                id => scene
                    .instances
                    .get(id as usize - 1)
                    .map_or(0, |i| 1 + i.category.index() as u8),
            })
            .collect(),
    };
    Ok((sample, cats))
}

impl WorldSource {
    pub fn new(
        scene: SceneConfig,
        seed: u64,
        sketches_per_class: Option<u64>,
        sketch: &SketchEncoderConfig,
    ) -> Self {
        Self {
            scene,
            seed,
            sketches_per_class,
            preprocess: PreprocessConfig::from(sketch),
        }
    }

    fn generate(&self, seed: u64) -> Result<Scene> {
        Scene::generate(&self.scene, seed).map_err(|e| TrainError::Data(e.to_string()))
    }

    /// Evaluation scene `i` of `split` with its queries and their categories.
    pub fn eval_scene(&self, split: SketchSplit, i: u64) -> Result<(Scene, Sample, Vec<Category>)> {
        let seed = EVAL_DOMAIN | (self.seed.wrapping_mul(0x1_0000) + i);
        let scene = self.generate(seed)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ split.name().len() as u64);
        let mut pick = |r: &mut ChaCha8Rng| r.random_range(0..1_000_000u64);
        let (sample, cats) = scene_sample(&scene, split, &mut rng, &mut pick, &self.preprocess)?;
        Ok((scene, sample, cats))
    }
}

impl DataSource for WorldSource {
    fn sample(&mut self, iteration: u64) -> Result<Sample> {
        // Scenes without any graspable object carry no signal: skip to the next seed.
        for attempt in 0..16u64 {
            let seed = (self.seed.wrapping_mul(0x9E37_79B9) ^ (iteration << 4 | attempt))
                & (EVAL_DOMAIN - 1);
            let scene = self.generate(seed)?;
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let k = self.sketches_per_class;
            let mut pick = |r: &mut ChaCha8Rng| match k {
                Some(k) => r.random_range(0..k.max(1)),
                None => r.random_range(0..1u64 << 40),
            };
            let (sample, _) = scene_sample(
                &scene,
                SketchSplit::Train,
                &mut rng,
                &mut pick,
                &self.preprocess,
            )?;
            if !sample.queries.is_empty() {
                return Ok(sample);
            }
        }
        Err(TrainError::Data(format!(
            "16 scenes in a row at iteration {iteration} have no graspable object"
        )))
    }

    fn sketch_batch(
        &self,
        rng: &mut ChaCha8Rng,
        per_class: usize,
    ) -> Result<Option<Vec<(SketchGraph, u32)>>> {
        let mut out = Vec::with_capacity(per_class * Category::ALL.len());
        for c in Category::ALL {
            for _ in 0..per_class {
                let idx = match self.sketches_per_class {
                    Some(k) => rng.random_range(0..k.max(1)),
                    None => rng.random_range(0..1u64 << 40),
                };
                let g = sketch_graph(c, SketchSplit::Train, idx, &self.preprocess)?;
                out.push((g, c.index() as u32));
            }
        }
        Ok(Some(out))
    }
}
