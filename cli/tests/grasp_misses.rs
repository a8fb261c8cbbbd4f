//! `scripts/grasp_misses.py` is an independent reading of `eval --save-predictions` (its own
//! rotated-rectangle Jaccard, standard-library Python): on a small generated world and the
//! shipped model, the hits it counts per category equal the evaluator's R@1 times its queries,
//! and every query it reads lands in exactly one class.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

const EXE: &str = env!("CARGO_BIN_EXE_sketchgrasp");

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().expect("the command starts");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{cmd:?} failed:\n{text}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn the_misses_script_counts_the_evaluators_hits() {
    let dir = tempfile::tempdir().unwrap();
    let (data, preds, json) = (
        dir.path().join("world"),
        dir.path().join("preds.json"),
        dir.path().join("eval.json"),
    );
    run(Command::new(EXE)
        .args(["world", "generate", "--scenes", "6", "--seed", "77"])
        .args([
            "--width",
            "320",
            "--height",
            "240",
            "--test-fraction",
            "1",
            "--out",
        ])
        .arg(&data));
    run(Command::new(EXE)
        .args(["eval", "--split", "synthetic-testA", "--data"])
        .arg(&data)
        .arg("--save-predictions")
        .arg(&preds)
        .arg("--json")
        .arg(&json));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/grasp_misses.py");
    let table = run(Command::new("python3").arg(script).arg(&data).arg(&preds));

    let eval: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let mut want = BTreeMap::new();
    for (category, v) in eval["per_category"]
        .as_object()
        .expect("per-category figures")
    {
        let queries = v["queries"].as_u64().unwrap();
        let hits = (v["R@1"].as_f64().unwrap() * queries as f64).round() as u64;
        want.insert(category.clone(), (queries, hits));
    }
    // Rows: | category | queries | hit | other object | nowhere | off the axis | off the place |
    let mut got = BTreeMap::new();
    for row in table.lines().skip(2) {
        let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
        let n: Vec<u64> = cells[1..].iter().map(|c| c.parse().unwrap()).collect();
        assert_eq!(
            n[0],
            n[1..].iter().sum::<u64>(),
            "one class per query: {row}"
        );
        got.insert(cells[0].to_string(), (n[0], n[1]));
    }
    assert!(
        want.len() >= 5,
        "the world asks for most categories: {want:?}"
    );
    assert!(
        want.values().any(|&(q, h)| h > 0 && h < q),
        "some category both hits and misses, so the comparison can tell: {want:?}"
    );
    assert_eq!(
        got, want,
        "(queries, hits) per category: script against evaluator\n{table}"
    );
}
