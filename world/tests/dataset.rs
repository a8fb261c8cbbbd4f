//! `world generate`'s library path end to end: determinism, VMRD read-back, masks, evaluation.

use sketchgrasp_world::dataset::{write_dataset, DatasetConfig};
use sketchgrasp_world::eval::{parse_predictions, EvalSet};
use sketchgrasp_world::vmrd::VmrdDataset;
use sketchgrasp_world::{SceneConfig, SketchSplit};
use std::collections::BTreeMap;
use std::path::Path;

fn small() -> DatasetConfig {
    DatasetConfig {
        scenes: 6,
        seed: 42,
        scene: SceneConfig::with_size(160, 120),
        test_fraction: 0.5,
        sketches: [3, 2, 2],
    }
}

fn all_files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn same_seed_same_bytes_and_read_back() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let mut ticks = 0;
    write_dataset(a.path(), &small(), |_| ticks += 1).unwrap();
    write_dataset(b.path(), &small(), |_| {}).unwrap();
    assert_eq!(ticks, 6);
    let (fa, fb) = (all_files(a.path()), all_files(b.path()));
    assert!(fa.len() > 6 * 6);
    assert_eq!(fa, fb, "same seed must give the same bytes");

    let ds = VmrdDataset::open(a.path()).unwrap();
    let mut ids = ds.image_set("trainval").unwrap();
    ids.extend(ds.image_set("test").unwrap());
    assert_eq!(ids.len(), 6);
    let mut grasps = 0;
    for id in &ids {
        let mask = image::open(a.path().join("Masks").join(format!("{id}.png")))
            .unwrap()
            .to_luma8();
        for (obj, gs) in ds.ground_truth(id).unwrap() {
            for g in gs {
                let m = mask.get_pixel(g.x as u32, g.y as u32).0[0];
                assert_eq!(
                    m as u32, obj.index,
                    "{id}: grasp of {} outside its mask",
                    obj.name
                );
                grasps += 1;
            }
        }
    }
    assert!(grasps > 6, "{grasps} grasps");
}

#[test]
fn evaluation_of_oracle_baseline_and_predictions_files() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &small(), |_| {}).unwrap();
    let (set, unknown) = EvalSet::load(dir.path(), "test", SketchSplit::TestA).unwrap();
    assert_eq!(unknown, 0);
    let n = set.num_queries();
    assert!(n > 0);

    // An oracle returning the sketched category's own ground truth is always right at rank 1.
    let truth: BTreeMap<(String, _), Vec<_>> = set
        .images
        .iter()
        .flat_map(|i| {
            i.by_category
                .iter()
                .map(move |(c, g)| ((i.id.clone(), *c), g.clone()))
        })
        .collect();
    let (m, results) = set
        .evaluate(|q| Ok::<_, ()>(truth[&(q.image_id.to_string(), q.category)].clone()))
        .unwrap();
    assert_eq!(m.queries, n);
    assert_eq!(m.recall[0], 1.0);
    let by_size = set.top1_by_categories(&results);
    assert_eq!(by_size.iter().map(|r| r.2).sum::<usize>(), n);
    for &(cats, hits, queries) in &by_size {
        assert_eq!(hits, queries, "the oracle misses in {cats}-category images");
        // Each image of `cats` categories asks `cats` queries.
        let images = set
            .images
            .iter()
            .filter(|i| i.by_category.len() == cats)
            .count();
        assert_eq!(queries, cats * images);
    }

    // Predicting nothing scores zero everywhere.
    let (m, results) = set.evaluate(|_| Ok::<_, ()>(Vec::new())).unwrap();
    assert!(m.recall.iter().chain(&m.precision).all(|&v| v == 0.0));
    assert!(set.top1_by_categories(&results).iter().all(|r| r.1 == 0));

    // The sketch-agnostic baseline sits between the two: with one category per image it is
    // perfect, with several it is not (unless the categories' grasps overlap).
    let (m, _) = set.evaluate(set.sketch_agnostic(0)).unwrap();
    assert!(m.recall[3] > 0.0 && m.recall[0] <= 1.0);

    // A predictions file scores the same as the oracle when it holds the truth.
    let entries: Vec<serde_json::Value> = truth
        .iter()
        .map(|((id, c), g)| serde_json::json!({"image": id, "category": c, "grasps": g}))
        .collect();
    let text = serde_json::json!({ "predictions": entries }).to_string();
    let preds = parse_predictions(&text, "p.json", &set).unwrap();
    let (m, _) = set
        .evaluate(|q| {
            Ok::<_, ()>(
                preds
                    .get(&(q.image_id.to_string(), q.category))
                    .cloned()
                    .unwrap_or_default(),
            )
        })
        .unwrap();
    assert_eq!(m.recall[0], 1.0);

    // Bad files: errors name the file and the line or the entry.
    let id = &set.images[0].id;
    let bad_cases = [
        (
            "{\"predictions\": [\n{\"image\": \"x\", \"category\": \"spoon\", \"grasps\": []}]}",
            "p.json:2:",
        ),
        ("{\"predictions\": [\n\n{\"image\": 3}]}", "p.json:3:"),
        (
            "{\"predictions\": [{\"image\": \"nope\", \"category\": \"cup\", \"grasps\": []}]}",
            "predictions[0]",
        ),
    ];
    for (text, expect) in bad_cases {
        let err = parse_predictions(text, "p.json", &set)
            .unwrap_err()
            .to_string();
        assert!(err.contains(expect), "{err}");
    }
    let neg = format!(
        "{{\"predictions\": [{{\"image\": \"{id}\", \"category\": \"cup\", \"grasps\": [{{\"x\": 1, \"y\": 1, \"w\": -3, \"h\": 2, \"theta_deg\": 0, \"score\": 1}}]}}]}}"
    );
    let err = parse_predictions(&neg, "p.json", &set)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("grasps[0]") && err.contains(id.as_str()),
        "{err}"
    );
}
