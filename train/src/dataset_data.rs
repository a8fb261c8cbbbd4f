//! Training data from a VMRD-layout dataset on disk (`--data DIR`), e.g. one written by
//! `sketchgrasp world generate`: the `trainval` image set's colour images and per-object grasps,
//! and the train-split sketches in `sketches/train/<category>.ndjson`. Iteration `i` uses image
//! `ids[mix(seed, i) mod n]`; every category present (with grasps) becomes a query with a random
//! sketch of its category. With `sketches_per_class = K` only the first K sketches of each file
//! are used (the paper's few-shot setting).

use crate::data::{DataSource, Labelled, Query, Sample};
use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sketchgrasp_model::config::SketchEncoderConfig;
use sketchgrasp_sketch::{load_file, preprocess, Format, PreprocessConfig, Sketch};
use sketchgrasp_world::vmrd::VmrdDataset;
use sketchgrasp_world::Category;
use std::collections::BTreeMap;
use std::path::Path;

pub struct DatasetSource {
    dataset: VmrdDataset,
    ids: Vec<String>,
    sketches: BTreeMap<Category, Vec<SketchGraph>>,
    seed: u64,
    width: usize,
    height: usize,
}

fn data_err(what: impl std::fmt::Display) -> TrainError {
    TrainError::Data(what.to_string())
}

/// The GCN's graph of a sketch, through the runtime's preprocessing.
pub fn graph_of(sketch: &Sketch, pre: &PreprocessConfig) -> Result<SketchGraph> {
    let g = preprocess(sketch, pre).map_err(data_err)?;
    let nb = g.neighbours();
    let neighbours = (0..g.num_nodes())
        .map(|i| nb.of(i).iter().map(|&j| j as usize).collect())
        .collect();
    SketchGraph::from_parts(g.nodes.clone(), neighbours)
}

impl DatasetSource {
    /// Opens `root`, lists `trainval` and loads the train sketches; images must be
    /// `width × height` (the model's input), checked as they are read.
    pub fn open(
        root: &Path,
        seed: u64,
        sketches_per_class: Option<u64>,
        sketch: &SketchEncoderConfig,
        width: usize,
        height: usize,
    ) -> Result<Self> {
        let dataset = VmrdDataset::open(root).map_err(data_err)?;
        let ids = dataset.image_set("trainval").map_err(data_err)?;
        if ids.is_empty() {
            return Err(data_err(format!(
                "{}: ImageSets/Main/trainval.txt lists no image",
                root.display()
            )));
        }
        let pre = PreprocessConfig::from(sketch);
        let mut sketches = BTreeMap::new();
        for c in Category::ALL {
            let path = root
                .join("sketches/train")
                .join(format!("{}.ndjson", c.name()));
            if !path.exists() {
                continue;
            }
            let file = load_file(&path, Format::Auto)
                .map_err(|e| data_err(format!("{}: {e}", path.display())))?;
            if !file.skipped.is_empty() {
                eprintln!(
                    "note: {}: {} bad sketches skipped",
                    path.display(),
                    file.skipped.len()
                );
            }
            let keep = sketches_per_class.map_or(usize::MAX, |k| k as usize);
            let graphs = file
                .sketches
                .iter()
                .take(keep)
                .map(|s| graph_of(s, &pre))
                .collect::<Result<Vec<_>>>()?;
            if !graphs.is_empty() {
                sketches.insert(c, graphs);
            }
        }
        if sketches.is_empty() {
            return Err(data_err(format!(
                "{}: no train sketches (expected sketches/train/<category>.ndjson)",
                root.display()
            )));
        }
        Ok(Self {
            dataset,
            ids,
            sketches,
            seed,
            width,
            height,
        })
    }

    pub fn num_images(&self) -> usize {
        self.ids.len()
    }

    fn image_sample(&self, id: &str, rng: &mut ChaCha8Rng) -> Result<Sample> {
        let path = self.dataset.image_path(id);
        let img = image::open(&path)
            .map_err(|e| data_err(format!("{}: {e}", path.display())))?
            .to_rgb8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        if (w, h) != (self.width, self.height) {
            return Err(data_err(format!(
                "{}: {w}×{h}, but the model's input is {}×{} (regenerate the data at that size)",
                path.display(),
                self.width,
                self.height
            )));
        }
        let mut by_category: BTreeMap<Category, Vec<_>> = BTreeMap::new();
        for (object, grasps) in self.dataset.ground_truth(id).map_err(data_err)? {
            // Objects outside our categories or without sketches cannot be queried.
            let Ok(c) = Category::from_name(&object.name) else {
                continue;
            };
            if !grasps.is_empty() && self.sketches.contains_key(&c) {
                by_category.entry(c).or_default().extend(grasps);
            }
        }
        let mut cats: Vec<Category> = by_category.keys().copied().collect();
        cats.shuffle(rng);
        let queries = cats
            .into_iter()
            .map(|c| {
                let list = &self.sketches[&c];
                Query {
                    graph: list[rng.random_range(0..list.len())].clone(),
                    grasps: by_category[&c].clone(),
                }
            })
            .collect();
        Ok(Sample {
            width: w,
            height: h,
            rgb: img.as_raw().iter().map(|&v| v as f32 / 255.0).collect(),
            queries,
            labels: Vec::new(),
        })
    }
}

impl DataSource for DatasetSource {
    fn sample(&mut self, iteration: u64) -> Result<Sample> {
        // Images without a queryable object carry no signal: try the next draw.
        for attempt in 0..16u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(
                self.seed.wrapping_mul(0x9E37_79B9) ^ (iteration << 4 | attempt),
            );
            let id = self.ids[rng.random_range(0..self.ids.len())].clone();
            let sample = self.image_sample(&id, &mut rng)?;
            if !sample.queries.is_empty() {
                return Ok(sample);
            }
        }
        Err(data_err(format!(
            "16 images in a row at iteration {iteration} have no object with grasps and sketches"
        )))
    }

    fn sketch_batch(&self, rng: &mut ChaCha8Rng, per_class: usize) -> Result<Option<Labelled>> {
        let mut out = Vec::new();
        for (c, list) in &self.sketches {
            for _ in 0..per_class {
                out.push((
                    list[rng.random_range(0..list.len())].clone(),
                    c.index() as u32,
                ));
            }
        }
        Ok(Some(out))
    }
}
