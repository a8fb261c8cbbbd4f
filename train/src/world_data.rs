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
    /// The world of the evaluation scenes.
    pub scene: SceneConfig,
    /// The world of the training scenes: `scene`, unless [`WorldSource::with_train_objects`]
    /// changed how many objects they hold.
    pub train_scene: SceneConfig,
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
            train_scene: scene.clone(),
            scene,
            seed,
            sketches_per_class,
            preprocess: PreprocessConfig::from(sketch),
        }
    }

    /// Training scenes with `min..=max` objects (evaluation scenes keep theirs): more objects
    /// give each query more distractors to tell its object from.
    pub fn with_train_objects(mut self, min: usize, max: usize) -> Result<Self> {
        self.train_scene.min_objects = min;
        self.train_scene.max_objects = max;
        self.train_scene
            .validate()
            .map_err(|e| TrainError::Data(format!("training scenes: {e}")))?;
        Ok(self)
    }

    fn generate(config: &SceneConfig, seed: u64) -> Result<Scene> {
        Scene::generate(config, seed).map_err(|e| TrainError::Data(e.to_string()))
    }

    /// Evaluation scene `i` of `split` with its queries and their categories.
    pub fn eval_scene(&self, split: SketchSplit, i: u64) -> Result<(Scene, Sample, Vec<Category>)> {
        let seed = EVAL_DOMAIN | (self.seed.wrapping_mul(0x1_0000) + i);
        let scene = Self::generate(&self.scene, seed)?;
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
            let scene = Self::generate(&self.train_scene, seed)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn source() -> WorldSource {
        let sketch = sketchgrasp_model::config::ModelConfig::paper().sketch;
        WorldSource::new(SceneConfig::with_size(96, 64), 3, None, &sketch)
    }

    #[test]
    fn training_scenes_take_the_object_count_and_evaluation_scenes_keep_theirs() {
        let mut single = source().with_train_objects(1, 1).unwrap();
        let mut crowded = source().with_train_objects(6, 6).unwrap();
        let (mut most_single, mut most_crowded) = (0, 0);
        for i in 0..8 {
            most_single = most_single.max(single.sample(i).unwrap().queries.len());
            most_crowded = most_crowded.max(crowded.sample(i).unwrap().queries.len());
        }
        assert_eq!(most_single, 1);
        assert!(
            most_crowded >= 4,
            "at most {most_crowded} queries in 6-object scenes"
        );
        let plain = source();
        for s in [&single, &crowded] {
            let (a, _, _) = s.eval_scene(SketchSplit::TestA, 2).unwrap();
            let (b, _, _) = plain.eval_scene(SketchSplit::TestA, 2).unwrap();
            assert_eq!(a.rgb, b.rgb);
        }
    }

    #[test]
    fn an_impossible_object_count_is_refused_by_name() {
        for (min, max) in [(0, 3), (5, 3), (1, 9)] {
            let e = source().with_train_objects(min, max).err().unwrap();
            assert!(e.to_string().contains("training scenes"), "{e}");
        }
    }
}
