//! The paper's evaluation over a VMRD-layout dataset: queries, predictors, scoring.
//!
//! A query is (image, category): find a grasp on an object of that category, asked with a sketch
//! from the chosen split. Queries are every test image × every category present with at least one
//! ground-truth grasp; the sketch is drawn deterministically from the split's set for that
//! category. Scoring needs only `Annotations/` and `Grasps/` (and the sketch files, to hand
//! sketches to predictors that use them).

use crate::human::{human_sketches, HumanSplit};
use crate::metrics::{ranked_correctness, Metrics};
use crate::noise::mix64;
use crate::sketches::{read_quickdraw_ndjson, QuickDrawRecord};
use crate::vmrd::VmrdDataset;
use crate::{generate_sketch, Category, LoadError, SketchSplit, Strokes};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Deserialize;
use sketchgrasp_model::grasp::Grasp;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// One ground-truth image: per category present, its objects' grasps pooled.
#[derive(Clone, Debug)]
pub struct EvalImage {
    pub id: String,
    pub by_category: BTreeMap<Category, Vec<Grasp>>,
    /// Every ground-truth grasp of every object, whatever its category.
    pub all_grasps: Vec<Grasp>,
}

/// A question to a predictor.
#[derive(Clone, Debug)]
pub struct Query<'a> {
    pub image_id: &'a str,
    pub image_path: PathBuf,
    pub category: Category,
    pub sketch: &'a Strokes,
    pub sketch_key_id: &'a str,
}

/// Where the sketches that ask the queries come from.
#[derive(Clone, Debug, PartialEq)]
pub enum SketchSet {
    /// A split of the shipped human sketches ([`crate::human`]); `world generate` also writes
    /// them to `sketches/<split>/`, but they are read from the binary, so every dataset is
    /// scored with the same sketches.
    Human(HumanSplit),
    /// Generated sketches: the dataset's `sketches/synthetic-<split>/`, or the generator's
    /// first 20 per category where a dataset has none.
    Synthetic(SketchSplit),
    /// Any folder of `<category>.ndjson` files (a user's own drawings); categories without a
    /// file ask no queries.
    Folder(PathBuf),
}

impl SketchSet {
    /// `testA`, `testB`, `validation`, `train` (human) or `synthetic-testA`, `synthetic-testB`,
    /// `synthetic-train` (generated).
    pub fn from_name(s: &str) -> Option<Self> {
        match s.strip_prefix("synthetic-") {
            Some(rest) => SketchSplit::from_name(rest).map(SketchSet::Synthetic),
            None => HumanSplit::from_name(s).map(SketchSet::Human),
        }
    }

    /// The names [`SketchSet::from_name`] takes.
    pub const NAMES: &'static str =
        "testA, testB, validation, train (human) or synthetic-testA, synthetic-testB, synthetic-train";

    pub fn name(&self) -> String {
        match self {
            SketchSet::Human(h) => h.name().to_string(),
            SketchSet::Synthetic(s) => format!("synthetic-{}", s.name()),
            SketchSet::Folder(p) => p.display().to_string(),
        }
    }

    /// Mixed into each query's sketch pick; the generated splits keep their historical tags.
    fn pick_tag(&self) -> u64 {
        match self {
            SketchSet::Synthetic(s) => *s as u64,
            SketchSet::Human(h) => 16 + *h as u64,
            SketchSet::Folder(_) => 32,
        }
    }
}

impl From<SketchSplit> for SketchSet {
    fn from(s: SketchSplit) -> Self {
        SketchSet::Synthetic(s)
    }
}

/// The queries of one split, ready to score.
#[derive(Clone, Debug)]
pub struct EvalSet {
    pub dataset: VmrdDataset,
    pub sketch_set: SketchSet,
    pub images: Vec<EvalImage>,
    sketches: HashMap<Category, Vec<(String, Strokes)>>,
}

fn read_sketch_file(p: &Path) -> Result<Vec<(String, Strokes)>, LoadError> {
    let f = std::fs::File::open(p).map_err(|source| LoadError::Io {
        file: p.display().to_string(),
        source,
    })?;
    Ok(
        read_quickdraw_ndjson(std::io::BufReader::new(f), &p.display().to_string())
            .map_err(|e| LoadError::Invalid {
                file: p.display().to_string(),
                message: e.to_string(),
            })?
            .into_iter()
            .map(|r: QuickDrawRecord| (r.key_id.clone(), r.strokes()))
            .collect(),
    )
}

/// Score of one query.
#[derive(Clone, Debug)]
pub struct QueryResult {
    pub image_id: String,
    pub category: Category,
    pub correct: Vec<bool>,
}

impl EvalSet {
    /// Loads the ground truth of `image_set` and the sketches of `sketches`. Objects whose name
    /// is not one of our categories are skipped (counted in the return value's second field).
    pub fn load(
        root: &Path,
        image_set: &str,
        sketches: impl Into<SketchSet>,
    ) -> Result<(Self, usize), LoadError> {
        let sketch_set = sketches.into();
        let dataset = VmrdDataset::open(root)?;
        let ids = dataset.image_set(image_set)?;
        let mut images = Vec::new();
        let mut unknown = 0;
        for id in ids {
            let mut by_category: BTreeMap<Category, Vec<Grasp>> = BTreeMap::new();
            let mut all_grasps = Vec::new();
            for (obj, grasps) in dataset.ground_truth(&id)? {
                all_grasps.extend(grasps.iter().copied());
                match Category::from_name(&obj.name) {
                    Ok(c) if !grasps.is_empty() => by_category.entry(c).or_default().extend(grasps),
                    Ok(_) => {}
                    Err(_) => unknown += 1,
                }
            }
            images.push(EvalImage {
                id,
                by_category,
                all_grasps,
            });
        }
        let mut sketches = HashMap::new();
        for c in Category::ALL {
            let list = match &sketch_set {
                SketchSet::Human(h) => human_sketches(c, *h)
                    .iter()
                    .map(|s| (s.key_id.clone(), s.strokes.clone()))
                    .collect(),
                SketchSet::Synthetic(split) => {
                    let p = root
                        .join("sketches")
                        .join(format!("synthetic-{}", split.name()))
                        .join(format!("{}.ndjson", c.name()));
                    let list = if p.exists() {
                        read_sketch_file(&p)?
                    } else {
                        Vec::new()
                    };
                    // A dataset from elsewhere may lack our sketch files: the generator's.
                    if list.is_empty() {
                        (0..20)
                            .map(|i| {
                                (
                                    crate::sketches::sketch_key_id(c, *split, i),
                                    generate_sketch(c, *split, i),
                                )
                            })
                            .collect()
                    } else {
                        list
                    }
                }
                SketchSet::Folder(dir) => {
                    let p = dir.join(format!("{}.ndjson", c.name()));
                    if p.exists() {
                        read_sketch_file(&p)?
                    } else {
                        Vec::new()
                    }
                }
            };
            if !list.is_empty() {
                sketches.insert(c, list);
            }
        }
        if sketches.is_empty() {
            return Err(LoadError::Missing {
                file: sketch_set.name(),
                what: "sketches: no <category>.ndjson file with a sketch of our categories".into(),
            });
        }
        // A category nobody drew asks no queries.
        for img in &mut images {
            img.by_category.retain(|c, _| sketches.contains_key(c));
        }
        Ok((
            Self {
                dataset,
                sketch_set,
                images,
                sketches,
            },
            unknown,
        ))
    }

    /// The categories that have sketches to ask with.
    pub fn sketched_categories(&self) -> Vec<Category> {
        Category::ALL
            .into_iter()
            .filter(|c| self.sketches.contains_key(c))
            .collect()
    }

    /// Number of queries.
    pub fn num_queries(&self) -> usize {
        self.images.iter().map(|i| i.by_category.len()).sum()
    }

    /// Scores a predictor: it gets each query and returns grasps (re-ranked here by score,
    /// highest first).
    pub fn evaluate<E>(
        &self,
        mut predict: impl FnMut(&Query) -> Result<Vec<Grasp>, E>,
    ) -> Result<(Metrics, Vec<QueryResult>), E> {
        let mut results = Vec::new();
        for img in &self.images {
            for (&category, gts) in &img.by_category {
                let list = &self.sketches[&category];
                let pick = (mix64(
                    fxhash(&img.id)
                        ^ ((category.index() as u64) << 56)
                        ^ self.sketch_set.pick_tag(),
                ) % list.len() as u64) as usize;
                let (key, sketch) = &list[pick];
                let q = Query {
                    image_id: &img.id,
                    image_path: self.dataset.image_path(&img.id),
                    category,
                    sketch,
                    sketch_key_id: key,
                };
                let mut pred = predict(&q)?;
                pred.sort_by(|a, b| b.score.total_cmp(&a.score));
                results.push(QueryResult {
                    image_id: img.id.clone(),
                    category,
                    correct: ranked_correctness(&pred, gts),
                });
            }
        }
        let per: Vec<Vec<bool>> = results.iter().map(|r| r.correct.clone()).collect();
        Ok((Metrics::from_queries(&per), results))
    }

    /// R@1 by how many categories the query's image holds (with one there is nothing to confuse
    /// the sketch with): `(categories, top-1 hits, queries)`, fewest categories first.
    pub fn top1_by_categories(&self, results: &[QueryResult]) -> Vec<(usize, usize, usize)> {
        let size: HashMap<&str, usize> = self
            .images
            .iter()
            .map(|i| (i.id.as_str(), i.by_category.len()))
            .collect();
        let mut by: BTreeMap<usize, (usize, usize)> = BTreeMap::new();
        for r in results {
            let e = by
                .entry(size.get(r.image_id.as_str()).copied().unwrap_or(0))
                .or_default();
            e.0 += r.correct.first().copied().unwrap_or(false) as usize;
            e.1 += 1;
        }
        by.into_iter().map(|(n, (hit, q))| (n, hit, q)).collect()
    }

    /// R@1 per asked category: `(category, top-1 hits, queries)`, in category order.
    pub fn top1_by_category(results: &[QueryResult]) -> Vec<(Category, usize, usize)> {
        let mut by: BTreeMap<Category, (usize, usize)> = BTreeMap::new();
        for r in results {
            let e = by.entry(r.category).or_default();
            e.0 += r.correct.first().copied().unwrap_or(false) as usize;
            e.1 += 1;
        }
        by.into_iter().map(|(c, (hit, q))| (c, hit, q)).collect()
    }

    /// The sketch-agnostic baseline: ground-truth grasps drawn at random from all objects in the
    /// image, i.e. a perfect grasp detector that ignores the sketch.
    pub fn sketch_agnostic(
        &self,
        seed: u64,
    ) -> impl FnMut(&Query) -> Result<Vec<Grasp>, LoadError> + '_ {
        let by_id: HashMap<&str, &EvalImage> =
            self.images.iter().map(|i| (i.id.as_str(), i)).collect();
        move |q: &Query| {
            let img = by_id[q.image_id];
            let mut g = img.all_grasps.clone();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                seed ^ fxhash(q.image_id) ^ ((q.category.index() as u64) << 48),
            );
            g.shuffle(&mut rng);
            let n = g.len() as f32;
            for (r, x) in g.iter_mut().enumerate() {
                x.score = 1.0 - r as f32 / n.max(1.0);
            }
            Ok(g)
        }
    }
}

fn fxhash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

/// A predictions file: `{"predictions": [{"image", "category", "grasps": [{x, y, w, h, theta_deg,
/// score}]}]}`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictionsFile {
    pub predictions: Vec<PredictionEntry>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictionEntry {
    pub image: String,
    pub category: Category,
    pub grasps: Vec<Grasp>,
}

/// Parses and validates a predictions file against an evaluation set. Errors name the file and
/// the line (JSON syntax and types) or the entry (meaning).
pub fn parse_predictions(
    text: &str,
    file: &str,
    set: &EvalSet,
) -> Result<HashMap<(String, Category), Vec<Grasp>>, LoadError> {
    let parsed: PredictionsFile = serde_json::from_str(text).map_err(|e| LoadError::Parse {
        file: file.to_string(),
        line: e.line(),
        message: e.to_string(),
    })?;
    let known: std::collections::HashSet<&str> = set.images.iter().map(|i| i.id.as_str()).collect();
    let mut out = HashMap::new();
    for (i, entry) in parsed.predictions.into_iter().enumerate() {
        let bad = |message: String| LoadError::Invalid {
            file: file.to_string(),
            message: format!(
                "predictions[{i}] (image '{}', {}): {message}",
                entry.image, entry.category
            ),
        };
        if !known.contains(entry.image.as_str()) {
            return Err(bad("image is not in the evaluated image set".into()));
        }
        let mut grasps = Vec::with_capacity(entry.grasps.len());
        for (j, g) in entry.grasps.iter().enumerate() {
            let finite = [g.x, g.y, g.w, g.h, g.theta_deg, g.score]
                .iter()
                .all(|v| v.is_finite());
            if !finite || g.w <= 0.0 || g.h <= 0.0 {
                return Err(bad(format!(
                    "grasps[{j}] needs finite values and positive w and h"
                )));
            }
            grasps.push(*g);
        }
        if out
            .insert((entry.image.clone(), entry.category), grasps)
            .is_some()
        {
            return Err(bad("a second entry for the same image and category".into()));
        }
    }
    Ok(out)
}
