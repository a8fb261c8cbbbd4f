//! `sketchgrasp eval`: the paper's evaluation (Table I: R@k and P@k, k = 1, 3, 5, 10).
//!
//! The predictor is one of: a model directory (`--weights`, the detector's staged network), a
//! predictions file made elsewhere (`--predictions`), or the sketch-agnostic baseline. A model's
//! grasps can be saved in the predictions format (`--save-predictions`), to re-rank or score them
//! elsewhere and back here.

use anyhow::{bail, Context};
use sketchgrasp_model::grasp::Grasp;
use sketchgrasp_world::eval::{parse_predictions, EvalSet, Query, QueryResult, SketchSet};
use sketchgrasp_world::metrics::{landed_category, matches_any};
use sketchgrasp_world::metrics::{Metrics, KS};
use sketchgrasp_world::Category;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Baseline {
    /// Ground-truth grasps of all objects in the image, in random order.
    SketchAgnostic,
}

#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory (VMRD layout; scoring needs only Annotations/ and Grasps/).
    #[arg(long)]
    data: PathBuf,
    /// Sketch set that asks the queries: the human sketches' testA, testB, validation or train,
    /// or generated ones: synthetic-testA, synthetic-testB, synthetic-train.
    #[arg(long, default_value = "testA")]
    split: String,
    /// Ask with the sketches in this folder instead (`<category>.ndjson`, Quick, Draw! format,
    /// e.g. your own drawings); categories without a file ask nothing.
    #[arg(long, value_name = "DIR", conflicts_with = "split")]
    sketches: Option<PathBuf>,
    /// Image set listed in ImageSets/Main/.
    #[arg(long, default_value = "test")]
    image_set: String,
    /// Model directory (model.toml + model.safetensors) [default, when no other predictor is
    /// named: models/default/ here or in a parent directory]. Repeat it for an ensemble: the
    /// models' RPN and ROI outputs are averaged (they must share the input size, stride and
    /// anchors).
    #[arg(long, conflicts_with_all = ["predictions", "baseline"])]
    weights: Vec<PathBuf>,
    /// Run every model on the mirrored frame too and average the two views (test-time flip),
    /// whatever its `inference.mirror` says.
    #[arg(long, conflicts_with_all = ["no_mirror", "predictions", "baseline"])]
    mirror: bool,
    /// Run every model on the frame alone, whatever its `inference.mirror` says.
    #[arg(long, conflicts_with_all = ["predictions", "baseline"])]
    no_mirror: bool,
    /// Score predictions made elsewhere (JSON, see the module docs of sketchgrasp_world::eval).
    #[arg(long, conflicts_with = "baseline")]
    predictions: Option<PathBuf>,
    #[arg(long, value_enum)]
    baseline: Option<Baseline>,
    /// Also write the figures as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Grasps asked of the model per query.
    #[arg(long, default_value_t = 10)]
    top_k: usize,
    /// Also write the model's grasps per query, in the format `--predictions` reads.
    #[arg(long, value_name = "FILE.json", conflicts_with_all = ["predictions", "baseline"])]
    save_predictions: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let sketch_set = match &a.sketches {
        Some(dir) => {
            if !dir.is_dir() {
                bail!("--sketches {}: not a directory", dir.display());
            }
            SketchSet::Folder(dir.clone())
        }
        None => match SketchSet::from_name(&a.split) {
            Some(s) => s,
            None => bail!("--split '{}' is not one of {}", a.split, SketchSet::NAMES),
        },
    };
    let (set, unknown) = EvalSet::load(&a.data, &a.image_set, sketch_set)
        .with_context(|| format!("loading {} from {}", a.image_set, a.data.display()))?;
    if unknown > 0 {
        eprintln!("note: {unknown} annotated objects are not of our categories and were skipped");
    }
    if set.num_queries() == 0 {
        bail!(
            "{} '{}' has no queries (no objects with grasps)",
            a.data.display(),
            a.image_set
        );
    }
    let (method, metrics, results) = if let Some(p) = &a.predictions {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let preds = parse_predictions(&text, &p.display().to_string(), &set)?;
        let (m, r) = set.evaluate(|q: &Query| {
            Ok::<_, anyhow::Error>(
                preds
                    .get(&(q.image_id.to_string(), q.category))
                    .cloned()
                    .unwrap_or_default(),
            )
        })?;
        (format!("predictions {}", p.display()), m, r)
    } else if let Some(Baseline::SketchAgnostic) = a.baseline {
        let (m, r) = set.evaluate(set.sketch_agnostic(0))?;
        ("sketch-agnostic".to_string(), m, r)
    } else {
        // No other predictor named: the shipped model, as `demo` and `detect` use.
        let weights = match a.weights.is_empty() {
            true => vec![crate::model_dir::resolve(Path::new(
                crate::model_dir::DEFAULT,
            ))],
            false => a.weights.clone(),
        };
        let mirror = match (a.mirror, a.no_mirror) {
            (true, _) => Some(true),
            (_, true) => Some(false),
            _ => None,
        };
        let (name, metrics, results, predictions) =
            evaluate_model(&set, &weights, mirror, a.top_k)?;
        if let Some(out) = &a.save_predictions {
            std::fs::write(out, predictions_json(&predictions).to_string())
                .with_context(|| format!("writing {}", out.display()))?;
        }
        (name, metrics, results)
    };
    print_by_categories(&set.top1_by_categories(&results));
    let per_category = per_category(&results, &set.evaluate(set.sketch_agnostic(0))?.1);
    print_per_category(&per_category);
    let name = set.sketch_set.name();
    print_table(&name, &method, &metrics);
    if let Some(out) = &a.json {
        std::fs::write(out, to_json(&name, &metrics, &per_category).to_string())
            .with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

/// One asked category: queries, the method's R@1 and the sketch-agnostic oracle's.
struct CategoryRow {
    category: Category,
    queries: usize,
    r1: f64,
    oracle_r1: f64,
}

fn per_category(results: &[QueryResult], oracle: &[QueryResult]) -> Vec<CategoryRow> {
    let ours = EvalSet::top1_by_category(results);
    let base = EvalSet::top1_by_category(oracle);
    ours.into_iter()
        .map(|(category, hit, q)| {
            let (bh, bq) = base
                .iter()
                .find(|(c, _, _)| *c == category)
                .map_or((0, 0), |(_, h, q)| (*h, *q));
            CategoryRow {
                category,
                queries: q,
                r1: hit as f64 / q.max(1) as f64,
                oracle_r1: bh as f64 / bq.max(1) as f64,
            }
        })
        .collect()
}

fn print_per_category(rows: &[CategoryRow]) {
    println!("R@1 per asked category, beside the sketch-agnostic oracle's:");
    println!(
        "  {:<12} {:>7} {:>7} {:>7} {:>7}",
        "category", "queries", "R@1", "oracle", "ratio"
    );
    for r in rows {
        let ratio = if r.oracle_r1 > 0.0 {
            format!("{:.2}x", r.r1 / r.oracle_r1)
        } else {
            "-".into()
        };
        println!(
            "  {:<12} {:>7} {:>7.3} {:>7.3} {:>7}",
            r.category.name(),
            r.queries,
            r.r1,
            r.oracle_r1,
            ratio
        );
    }
}

/// One query's grasps: (image id, asked category, grasps in the image's pixels).
type QueryGrasps = (String, Category, Vec<Grasp>);

/// A model (or an ensemble) on every query: its name in the table, its figures, each query's
/// result and grasps. `mirror` overrides the models' `inference.mirror`.
fn evaluate_model(
    set: &EvalSet,
    dirs: &[PathBuf],
    mirror: Option<bool>,
    top_k: usize,
) -> anyhow::Result<(String, Metrics, Vec<QueryResult>, Vec<QueryGrasps>)> {
    use sketchgrasp_detector::ensemble::{detect_views, mirror_rgb8, View};
    use sketchgrasp_detector::Network;
    use sketchgrasp_sketch::{Sketch, Stroke};
    let nets = dirs
        .iter()
        .map(|dir| {
            Network::load(dir).with_context(|| format!("loading the model in {}", dir.display()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mirrored: Vec<bool> = nets
        .iter()
        .map(|n| mirror.unwrap_or(n.config().inference.mirror))
        .collect();
    let name = dirs
        .iter()
        .zip(&mirrored)
        .map(|(d, &m)| {
            let view = if m { " with its mirror" } else { "" };
            format!("{}{view}", d.display())
        })
        .collect::<Vec<_>>()
        .join(" + ");
    // Queries come image by image: encode each image once per view (model, mirrored or not).
    // With the size the network saw and the image's: it runs at its input width (grasps are
    // mapped back to the image's pixels).
    type Encoded = (
        Vec<(usize, sketchgrasp_model::Tensor, bool)>,
        (usize, usize),
        (usize, usize),
    );
    let mut cached: Option<(String, Encoded)> = None;
    // Grounding diagnostic: is the top grasp good on *some* object, whatever the sketch asked?
    let images: std::collections::HashMap<&str, &sketchgrasp_world::eval::EvalImage> =
        set.images.iter().map(|i| (i.id.as_str(), i)).collect();
    let (mut any_hits, mut queries) = (0usize, 0usize);
    let mut misses = MissKinds::default();
    let mut grounding = Grounding::default();
    let mut predictions = Vec::new();
    let (m, results) = set.evaluate(|q: &Query| -> anyhow::Result<Vec<Grasp>> {
        if cached.as_ref().is_none_or(|(id, _)| id != q.image_id) {
            let img = image::open(&q.image_path)
                .with_context(|| format!("reading {}", q.image_path.display()))?
                .to_rgb8();
            let (w, h) = (img.width() as usize, img.height() as usize);
            let flipped = mirrored
                .contains(&true)
                .then(|| mirror_rgb8(img.as_raw(), w, h));
            let mut fcs = Vec::new();
            let mut seen = (w, h);
            for (i, net) in nets.iter().enumerate() {
                let frames = std::iter::once((img.as_raw().as_slice(), false)).chain(
                    flipped
                        .as_deref()
                        .filter(|_| mirrored[i])
                        .map(|m| (m, true)),
                );
                for (rgb, is_mirror) in frames {
                    let (fc, s) = net
                        .encode_frame_single(rgb, w, h)
                        .with_context(|| format!("encoding {}", q.image_path.display()))?;
                    seen = s;
                    fcs.push((i, fc, is_mirror));
                }
            }
            cached = Some((q.image_id.to_string(), (fcs, seen, (w, h))));
        }
        let (fcs, seen, frame) = &cached.as_ref().expect("set above").1;
        let sketch = Sketch::new(q.sketch.iter().map(|s| Stroke::new(s.clone())).collect());
        let mut queries_folded = Vec::new();
        for net in &nets {
            let fs = net
                .encode_sketch(&sketch)
                .with_context(|| format!("encoding sketch {}", q.sketch_key_id))?;
            queries_folded.push(net.fold_query(&fs)?);
        }
        let views: Vec<View> = fcs
            .iter()
            .map(|(i, fc, is_mirror)| View {
                head: nets[*i].head(),
                fc: fc.view(),
                query: &queries_folded[*i],
                mirrored: *is_mirror,
            })
            .collect();
        // One plain view: the network's own detect, so single-model figures stay bit-for-bit
        // those of earlier builds (the fused path rounds through ln p).
        let detected = if views.len() == 1 {
            nets[0].detect(fcs[0].1.view(), &queries_folded[0], top_k)?
        } else {
            detect_views(&views, top_k)?
        };
        let grasps: Vec<Grasp> = detected
            .iter()
            .map(|g| sketchgrasp_detector::resize::to_frame(g, *seen, *frame))
            .collect();
        queries += 1;
        let best = grasps.iter().max_by(|a, b| a.score.total_cmp(&b.score));
        let image = images[q.image_id];
        any_hits += best.is_some_and(|g| matches_any(g, &image.all_grasps)) as usize;
        if let (Some(g), Some(target)) = (best, image.by_category.get(&q.category)) {
            misses.count(g, target, &image.all_grasps);
            grounding.count(q.category, landed_category(g, &image.by_category));
        }
        predictions.push((q.image_id.to_string(), q.category, grasps.clone()));
        Ok(grasps)
    })?;
    println!(
        "top-1 grasp valid on some object of the scene, whatever its category: {:.2}% ({any_hits} of \
         {queries}); the gap to R@1 is the sketch grounding",
        100.0 * any_hits as f64 / queries.max(1) as f64
    );
    misses.print(queries);
    grounding.print();
    Ok((format!("model {name}"), m, results, predictions))
}

/// The predictions file `--predictions` reads (`sketchgrasp_world::eval::parse_predictions`).
fn predictions_json(predictions: &[QueryGrasps]) -> serde_json::Value {
    let entries: Vec<serde_json::Value> = predictions
        .iter()
        .map(|(image, category, grasps)| {
            let grasps: Vec<serde_json::Value> = grasps
                .iter()
                .map(|g| {
                    serde_json::json!({"x": g.x, "y": g.y, "w": g.w, "h": g.h,
                        "theta_deg": g.theta_deg, "score": g.score})
                })
                .collect();
            serde_json::json!({"image": image, "category": category.name(), "grasps": grasps})
        })
        .collect();
    serde_json::json!({ "predictions": entries })
}

/// Where each query's top grasp landed, by the category the sketch asked for: the object whose
/// ground-truth grasps it overlaps most, or none.
#[derive(Default)]
struct Grounding {
    /// (asked, landed) → queries.
    counts: std::collections::BTreeMap<(Category, Option<Category>), usize>,
}

impl Grounding {
    fn count(&mut self, asked: Category, landed: Option<Category>) {
        *self.counts.entry((asked, landed)).or_default() += 1;
    }

    fn print(&self) {
        let short = |c: &Category| c.name().chars().take(6).collect::<String>();
        let mut head = format!("{:<24}", "top grasp on (queries):");
        for c in Category::ALL.iter() {
            head.push_str(&format!(" {:>6}", short(c)));
        }
        println!("{head}   none  on target");
        for asked in Category::ALL {
            let row: Vec<usize> = Category::ALL
                .iter()
                .map(|l| Some(*l))
                .chain([None])
                .map(|l| self.counts.get(&(asked, l)).copied().unwrap_or(0))
                .collect();
            let total: usize = row.iter().sum();
            if total == 0 {
                continue;
            }
            let mut line = format!("{:<24}", format!("  asked {}", asked.name()));
            for n in &row {
                line.push_str(&format!(" {n:>6}"));
            }
            let on = self.counts.get(&(asked, Some(asked))).copied().unwrap_or(0);
            line.push_str(&format!(" {:>8.1}%", 100.0 * on as f64 / total as f64));
            println!("{line}");
        }
    }
}

/// Why a top-1 grasp failed, first matching reason wins.
#[derive(Default)]
struct MissKinds {
    /// Overlaps a target grasp (Jaccard > 0.25) at the wrong angle.
    angle: usize,
    /// Right angle on the target, but too little overlap with any of its grasps.
    position: usize,
    /// A valid grasp, but on an object of another category.
    other_object: usize,
    /// Overlaps some ground-truth grasp, but matches none.
    near_grasp: usize,
    /// Overlaps no ground-truth grasp at all: background, or an unannotated part of an object.
    elsewhere: usize,
}

impl MissKinds {
    fn count(&mut self, g: &Grasp, target: &[Grasp], all: &[Grasp]) {
        use sketchgrasp_model::grasp::angle_difference_deg;
        use sketchgrasp_world::metrics::JACCARD_THRESHOLD as J;
        use sketchgrasp_world::metrics::{jaccard, ANGLE_THRESHOLD_DEG};
        if matches_any(g, target) {
            return;
        }
        let angle_ok =
            |t: &Grasp| angle_difference_deg(g.theta_deg, t.theta_deg) < ANGLE_THRESHOLD_DEG;
        if target.iter().any(|t| jaccard(g, t) > J) {
            self.angle += 1;
        } else if target.iter().any(|t| angle_ok(t) && jaccard(g, t) > 0.0) {
            self.position += 1;
        } else if matches_any(g, all) {
            self.other_object += 1;
        } else if all.iter().any(|t| jaccard(g, t) > 0.0) {
            self.near_grasp += 1;
        } else {
            self.elsewhere += 1;
        }
    }
    fn print(&self, queries: usize) {
        let pct = |n: usize| 100.0 * n as f64 / queries.max(1) as f64;
        println!(
            "top-1 misses, % of queries: wrong angle on the target {:.1}, right angle but off \
             position {:.1}, valid on another object {:.1}, overlapping a grasp but matching none {:.1}, overlapping \
             no grasp {:.1}",
            pct(self.angle),
            pct(self.position),
            pct(self.other_object),
            pct(self.near_grasp),
            pct(self.elsewhere)
        );
    }
}

/// R@1 by the number of categories in the query's image: how the grounding holds up in clutter.
fn print_by_categories(rows: &[(usize, usize, usize)]) {
    let cells: Vec<String> = rows
        .iter()
        .map(|&(n, hits, queries)| {
            format!(
                "{n}: {:.1} ({queries})",
                100.0 * hits as f64 / queries.max(1) as f64
            )
        })
        .collect();
    println!(
        "R@1 % by categories in the image (queries): {}",
        cells.join(", ")
    );
}

fn print_table(split: &str, method: &str, m: &Metrics) {
    println!("split {split}, {} queries (figures in %)", m.queries);
    let mut head = format!("{:<24}", "method");
    let mut row = format!("{:<24}", method);
    for (i, k) in KS.iter().enumerate() {
        head.push_str(&format!(" {:>6}", format!("R@{k}")));
        row.push_str(&format!(" {:>6.2}", 100.0 * m.recall[i]));
    }
    for (i, k) in KS.iter().enumerate() {
        head.push_str(&format!(" {:>6}", format!("P@{k}")));
        row.push_str(&format!(" {:>6.2}", 100.0 * m.precision[i]));
    }
    println!("{head}\n{row}");
}

fn to_json(split: &str, m: &Metrics, per_category: &[CategoryRow]) -> serde_json::Value {
    let mut obj = serde_json::Map::new();
    obj.insert("split".into(), split.into());
    let cats: serde_json::Map<String, serde_json::Value> = per_category
        .iter()
        .map(|r| {
            (
                r.category.name().to_string(),
                serde_json::json!({"queries": r.queries, "R@1": r.r1, "oracle_R@1": r.oracle_r1}),
            )
        })
        .collect();
    obj.insert("per_category".into(), cats.into());
    obj.insert("queries".into(), m.queries.into());
    for (i, k) in KS.iter().enumerate() {
        obj.insert(format!("R@{k}"), m.recall[i].into());
    }
    for (i, k) in KS.iter().enumerate() {
        obj.insert(format!("P@{k}"), m.precision[i].into());
    }
    serde_json::Value::Object(obj)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_world::dataset::{write_dataset, DatasetConfig};
    use sketchgrasp_world::SceneConfig;

    fn args(data: &std::path::Path) -> Args {
        Args {
            data: data.to_path_buf(),
            split: "testA".into(),
            sketches: None,
            image_set: "test".into(),
            weights: Vec::new(),
            mirror: false,
            no_mirror: false,
            predictions: None,
            baseline: None,
            json: None,
            top_k: 10,
            save_predictions: None,
        }
    }

    /// A synthetic dataset written under `dir/data`: `scenes` scenes of `w × h` from `seed`.
    fn dataset(
        dir: &std::path::Path,
        (scenes, seed): (usize, u64),
        (w, h): (u32, u32),
        test_fraction: f32,
        sketches: [usize; 3],
    ) -> PathBuf {
        let data = dir.join("data");
        let cfg = DatasetConfig {
            scenes,
            seed,
            scene: SceneConfig::with_size(w, h),
            test_fraction,
            sketches,
        };
        write_dataset(&data, &cfg, |_| {}).unwrap();
        data
    }

    fn small_dataset(dir: &std::path::Path) -> PathBuf {
        dataset(dir, (6, 5), (160, 120), 1.0, [1, 1, 1])
    }

    fn shipped_model() -> PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default")
    }

    #[test]
    fn a_sketch_folder_with_a_bad_line_is_refused_naming_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let data = small_dataset(dir.path());
        let mine = dir.path().join("mine");
        std::fs::create_dir_all(&mine).unwrap();
        let good = std::fs::read_to_string(data.join("sketches/testA/banana.ndjson")).unwrap();
        let first = good.lines().next().unwrap();
        std::fs::write(
            mine.join("banana.ndjson"),
            format!("{first}\n{{\"word\": 3}}\n"),
        )
        .unwrap();
        let e = run(Args {
            sketches: Some(mine.clone()),
            baseline: Some(Baseline::SketchAgnostic),
            ..args(&data)
        })
        .unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains("banana.ndjson:2"), "{msg}");
        // The same folder with the bad line gone scores the banana queries only.
        std::fs::write(mine.join("banana.ndjson"), format!("{first}\n")).unwrap();
        let json = dir.path().join("m.json");
        run(Args {
            sketches: Some(mine),
            baseline: Some(Baseline::SketchAgnostic),
            json: Some(json.clone()),
            ..args(&data)
        })
        .unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let cats = v["per_category"].as_object().unwrap();
        assert_eq!(cats.keys().collect::<Vec<_>>(), vec!["banana"]);
        // For the baseline itself, its R@1 is its oracle's.
        assert_eq!(cats["banana"]["R@1"], cats["banana"]["oracle_R@1"]);
    }

    #[test]
    fn unknown_split_names_and_missing_folders_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let data = small_dataset(dir.path());
        let e = run(Args {
            split: "testC".into(),
            baseline: Some(Baseline::SketchAgnostic),
            ..args(&data)
        })
        .unwrap_err();
        assert!(e.to_string().contains("synthetic-testA"), "{e}");
        let e = run(Args {
            sketches: Some(dir.path().join("nowhere")),
            baseline: Some(Baseline::SketchAgnostic),
            ..args(&data)
        })
        .unwrap_err();
        assert!(e.to_string().contains("nowhere"), "{e}");
        // Human and generated splits both score.
        for split in ["testA", "testB", "validation", "synthetic-testA"] {
            run(Args {
                split: split.into(),
                baseline: Some(Baseline::SketchAgnostic),
                ..args(&data)
            })
            .unwrap();
        }
    }

    #[test]
    fn saved_predictions_score_the_same_as_the_model() {
        let dir = tempfile::tempdir().unwrap();
        let data = dataset(dir.path(), (4, 5), (320, 240), 0.5, [3, 2, 2]);
        let model = shipped_model();
        let (saved, direct, rescored) = (
            dir.path().join("p.json"),
            dir.path().join("a.json"),
            dir.path().join("b.json"),
        );
        run(Args {
            weights: vec![model],
            json: Some(direct.clone()),
            save_predictions: Some(saved.clone()),
            ..args(&data)
        })
        .unwrap();
        run(Args {
            predictions: Some(saved.clone()),
            json: Some(rescored.clone()),
            ..args(&data)
        })
        .unwrap();
        let read = |p: &std::path::Path| -> serde_json::Value {
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
        };
        let file = read(&saved);
        let entries = file["predictions"].as_array().unwrap();
        assert!(!entries.is_empty());
        assert!(entries
            .iter()
            .all(|e| e["grasps"].as_array().unwrap().len() == 10));
        // Something to compare: the model finds some of the grasps on these scenes.
        assert!(read(&direct)["R@10"].as_f64().unwrap() > 0.0);
        assert_eq!(read(&direct), read(&rescored));
    }

    #[test]
    fn a_model_twice_scores_as_the_model_and_the_shipped_config_runs_its_mirror() {
        let dir = tempfile::tempdir().unwrap();
        let data = dataset(dir.path(), (2, 6), (320, 240), 1.0, [2, 2, 2]);
        let model = shipped_model();
        let outs = [0, 1, 2].map(|i| dir.path().join(format!("{i}.json")));
        let settings = [(1, false), (2, false), (1, true)];
        for (out, (copies, mirror)) in outs.iter().zip(settings) {
            run(Args {
                weights: vec![model.clone(); copies],
                mirror,
                no_mirror: !mirror,
                json: Some(out.clone()),
                ..args(&data)
            })
            .unwrap();
        }
        // The shipped model.toml asks for the mirrored view, so by default eval runs it.
        let auto = dir.path().join("auto.json");
        run(Args {
            weights: vec![model.clone()],
            json: Some(auto.clone()),
            ..args(&data)
        })
        .unwrap();
        let read = |p: &std::path::Path| -> serde_json::Value {
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
        };
        assert!(read(&outs[0])["R@10"].as_f64().unwrap() > 0.0);
        assert_eq!(read(&outs[0]), read(&outs[1]));
        assert!(read(&outs[2])["R@10"].as_f64().unwrap() > 0.0);
        assert_eq!(read(&auto), read(&outs[2]));
    }
}
