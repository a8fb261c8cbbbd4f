//! Training and evaluation data from the synthetic world, generated on the fly from a seed
//! (`--data synthetic:SEED`): scene `i` of a run is `Scene::generate(config, mix(SEED, i))`, its
//! queries are the categories present in it (in a seeded random order), each drawn as a train-split
//! sketch, preprocessed by `sketchgrasp-sketch` exactly as the runtime does. With
//! `sketches_per_class = K` (the paper's few-shot setting) only sketch indices `0..K` of each
//! category are ever used.
//!
//! Evaluation scenes come from a disjoint seed domain (bit 40 set), with testA / testB sketches.

use crate::data::{DataSource, Labelled, Query, Sample};
use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sketchgrasp_model::config::SketchEncoderConfig;
use sketchgrasp_sketch::{PreprocessConfig, Sketch, Stroke};
use sketchgrasp_world::{
    generate_sketch, human_sketches, pretrain_sketches, Category, HumanSplit, Scene, SceneConfig,
    SketchAugment, SketchSplit, Strokes,
};

/// Seeds of evaluation scenes live here, never reached by training scenes.
const EVAL_DOMAIN: u64 = 1 << 40;

/// Which sketches training draws: generated ones, real human ones (the human train split), or
/// a mix, optionally augmented the way people draw.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct SketchMix {
    /// Share of sketches drawn from the human train split; the rest are generated.
    pub human: f32,
    /// Apply [`SketchAugment`] to every training sketch.
    pub augment: bool,
    /// The sketch pretraining also classifies the 18 other Quick, Draw! categories.
    pub pretrain_others: bool,
}

pub struct WorldSource {
    /// The world of the evaluation scenes.
    pub scene: SceneConfig,
    /// The world of the training scenes: `scene`, unless [`WorldSource::with_train_objects`]
    /// changed how many objects they hold.
    pub train_scene: SceneConfig,
    pub seed: u64,
    pub sketches_per_class: Option<u64>,
    pub preprocess: PreprocessConfig,
    pub mix: SketchMix,
}

/// The stroke graph of `strokes`, via the runtime's preprocessing; `what` names it in errors.
pub fn strokes_graph(strokes: Strokes, pre: &PreprocessConfig, what: &str) -> Result<SketchGraph> {
    let sketch = Sketch::new(strokes.into_iter().map(Stroke::new).collect());
    crate::dataset_data::graph_of(&sketch, pre)
        .map_err(|e| TrainError::Data(format!("sketch {what}: {e}")))
}

/// The stroke graph of world sketch `(category, split, index)`, via the runtime's preprocessing.
pub fn sketch_graph(
    category: Category,
    split: SketchSplit,
    index: u64,
    pre: &PreprocessConfig,
) -> Result<SketchGraph> {
    strokes_graph(
        generate_sketch(category, split, index),
        pre,
        &format!("{} {} #{index}", category.name(), split.name()),
    )
}

/// A scene and one query per category present (that has grasps), each sketch from `sketch`.
pub fn scene_sample(
    scene: &Scene,
    rng: &mut ChaCha8Rng,
    sketch: &mut dyn FnMut(&mut ChaCha8Rng, Category) -> Result<SketchGraph>,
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
        let graph = sketch(rng, c)?;
        let grasps = scene
            .instances_of(c)
            .flat_map(|i| i.grasps.iter().copied())
            .collect();
        queries.push(Query { graph, grasps });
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
            mix: SketchMix::default(),
        }
    }

    /// Training sketches drawn as `mix` says.
    pub fn with_sketch_mix(mut self, mix: SketchMix) -> Result<Self> {
        if !(0.0..=1.0).contains(&mix.human) {
            return Err(TrainError::Data(format!(
                "the human sketch share must lie in [0, 1], got {}",
                mix.human
            )));
        }
        self.mix = mix;
        Ok(self)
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

    /// A training sketch of `c`: human or generated as [`SketchMix::human`] says, within the
    /// few-shot limit, augmented when [`SketchMix::augment`] is on. With the default mix it
    /// draws exactly what generated-only training always drew.
    fn train_sketch(&self, rng: &mut ChaCha8Rng, c: Category) -> Result<SketchGraph> {
        let human = self.mix.human > 0.0 && rng.random::<f32>() < self.mix.human;
        let (strokes, what) = if human {
            self.human_strokes(rng, c)
        } else {
            let idx = match self.sketches_per_class {
                Some(k) => rng.random_range(0..k.max(1)),
                None => rng.random_range(0..1u64 << 40),
            };
            (
                generate_sketch(c, SketchSplit::Train, idx),
                format!("{} train #{idx}", c.name()),
            )
        };
        self.finish(strokes, rng, &what)
    }

    /// A human train-split sketch of `c` within the few-shot limit, and its name.
    fn human_strokes(&self, rng: &mut ChaCha8Rng, c: Category) -> (Strokes, String) {
        let list = human_sketches(c, HumanSplit::Train);
        let n = self
            .sketches_per_class
            .map_or(list.len(), |k| (k.max(1) as usize).min(list.len()));
        let s = &list[rng.random_range(0..n)];
        (
            s.strokes.clone(),
            format!("human {} {}", c.name(), s.key_id),
        )
    }

    /// The graph of `strokes`, augmented when asked. An augmentation that leaves nothing the
    /// preprocessing accepts (e.g. only a dot) falls back to the sketch as drawn.
    fn finish(&self, strokes: Strokes, rng: &mut ChaCha8Rng, what: &str) -> Result<SketchGraph> {
        if self.mix.augment {
            let augmented = SketchAugment::default().apply(&strokes, rng);
            if let Ok(g) = strokes_graph(augmented, &self.preprocess, what) {
                return Ok(g);
            }
        }
        strokes_graph(strokes, &self.preprocess, what)
    }

    /// Evaluation scene `i` of `split` with its queries and their categories.
    pub fn eval_scene(&self, split: SketchSplit, i: u64) -> Result<(Scene, Sample, Vec<Category>)> {
        let seed = EVAL_DOMAIN | (self.seed.wrapping_mul(0x1_0000) + i);
        let scene = Self::generate(&self.scene, seed)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ split.name().len() as u64);
        let pre = &self.preprocess;
        let (sample, cats) = scene_sample(&scene, &mut rng, &mut |r, c| {
            sketch_graph(c, split, r.random_range(0..1_000_000u64), pre)
        })?;
        Ok((scene, sample, cats))
    }
}

/// `per_class` sketches of each of the eight categories, labelled with its class index.
fn per_category(
    per_class: usize,
    mut sketch: impl FnMut(Category) -> Result<SketchGraph>,
) -> Result<Vec<(SketchGraph, u32)>> {
    let mut out = Vec::with_capacity(per_class * Category::ALL.len());
    for c in Category::ALL {
        for _ in 0..per_class {
            out.push((sketch(c)?, c.index() as u32));
        }
    }
    Ok(out)
}

impl DataSource for WorldSource {
    fn sample(&mut self, iteration: u64) -> Result<Sample> {
        // Scenes without any graspable object carry no signal: skip to the next seed.
        for attempt in 0..16u64 {
            let seed = (self.seed.wrapping_mul(0x9E37_79B9) ^ (iteration << 4 | attempt))
                & (EVAL_DOMAIN - 1);
            let scene = Self::generate(&self.train_scene, seed)?;
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (sample, _) = scene_sample(&scene, &mut rng, &mut |r, c| self.train_sketch(r, c))?;
            if !sample.queries.is_empty() {
                return Ok(sample);
            }
        }
        Err(TrainError::Data(format!(
            "16 scenes in a row at iteration {iteration} have no graspable object"
        )))
    }

    /// The eight categories (classes 0-7), and with [`SketchMix::pretrain_others`] the 18
    /// pretraining categories' human sketches as classes 8-25.
    fn sketch_batch(&self, rng: &mut ChaCha8Rng, per_class: usize) -> Result<Option<Labelled>> {
        let mut out = per_category(per_class, |c| self.train_sketch(rng, c))?;
        if self.mix.pretrain_others {
            for (k, (word, list)) in pretrain_sketches().iter().enumerate() {
                for _ in 0..per_class {
                    let s = &list[rng.random_range(0..list.len())];
                    let g = self.finish(s.strokes.clone(), rng, &format!("{word} {}", s.key_id))?;
                    out.push((g, (Category::ALL.len() + k) as u32));
                }
            }
        }
        Ok(Some(out))
    }

    /// Human train-split sketches (within the few-shot limit), augmented when asked.
    fn human_sketches(&self, rng: &mut ChaCha8Rng, per_class: usize) -> Result<Option<Labelled>> {
        let out = per_category(per_class, |c| {
            let (strokes, what) = self.human_strokes(rng, c);
            self.finish(strokes, rng, &what)
        })?;
        Ok(Some(out))
    }

    /// Generated train-split sketches at random indices, augmented when asked and
    /// [`SketchMix::augment`] is on.
    fn generated_sketches(
        &self,
        rng: &mut ChaCha8Rng,
        per_class: usize,
        augment: bool,
    ) -> Result<Option<Labelled>> {
        let out = per_category(per_class, |c| {
            let idx = rng.random_range(0..1u64 << 40);
            let strokes = generate_sketch(c, SketchSplit::Train, idx);
            let what = format!("{} train #{idx}", c.name());
            if augment {
                self.finish(strokes, rng, &what)
            } else {
                strokes_graph(strokes, &self.preprocess, &what)
            }
        })?;
        Ok(Some(out))
    }

    /// The human validation split of the eight categories, as drawn (never augmented).
    fn validation_sketches(&self) -> Result<Option<Labelled>> {
        let mut out = Vec::new();
        for c in Category::ALL {
            for s in human_sketches(c, HumanSplit::Validation) {
                let what = format!("human {} {}", c.name(), s.key_id);
                out.push((
                    strokes_graph(s.strokes.clone(), &self.preprocess, &what)?,
                    c.index() as u32,
                ));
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

    #[test]
    fn human_few_shot_draws_only_the_first_k_human_train_sketches() {
        let src = source()
            .with_sketch_mix(SketchMix {
                human: 1.0,
                augment: false,
                pretrain_others: true,
            })
            .unwrap();
        let src = WorldSource {
            sketches_per_class: Some(2),
            ..src
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let batch = src.sketch_batch(&mut rng, 6).unwrap().unwrap();
        assert_eq!(batch.len(), 6 * (8 + 18));
        for (g, class) in &batch {
            let Some(c) = Category::ALL.get(*class as usize) else {
                assert!((*class as usize) < 8 + 18);
                continue;
            };
            let allowed: Vec<SketchGraph> = human_sketches(*c, HumanSplit::Train)[..2]
                .iter()
                .map(|s| strokes_graph(s.strokes.clone(), &src.preprocess, "x").unwrap())
                .collect();
            assert!(
                allowed.contains(g),
                "{} sketch outside the first 2",
                c.name()
            );
        }
        assert!(source()
            .with_sketch_mix(SketchMix {
                human: 1.5,
                ..SketchMix::default()
            })
            .is_err());
    }

    #[test]
    fn human_sketches_change_the_queries_not_the_scene() {
        let a = source().sample(4).unwrap();
        let mut human = source()
            .with_sketch_mix(SketchMix {
                human: 1.0,
                augment: true,
                pretrain_others: false,
            })
            .unwrap();
        let c = human.sample(4).unwrap();
        assert_eq!(a.rgb, c.rgb, "the scene does not depend on the sketches");
        assert_eq!(a.queries.len(), c.queries.len());
        assert_ne!(a.queries[0].graph, c.queries[0].graph);
    }
}
