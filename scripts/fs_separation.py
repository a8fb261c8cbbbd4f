"""How far apart the sketch encoder puts the categories: for each pair, the distance between the
two categories' mean Fs over the root-mean-square distance of a sketch to its own category's mean.
Below 1, a typical sketch sits nearer the other category's mean than its own spread.

Reads the files of `sketchgrasp sketch encode FILE --index I --weights DIR --json DIR/CAT-I.json`
(one per sketch; any number per category). Usage:
    .venv/bin/python scripts/fs_separation.py DIR [--pairs N]
"""
import argparse
import glob
import json
import os

import numpy as np


def load(directory):
    by_category = {}
    for path in sorted(glob.glob(os.path.join(directory, "*.json"))):
        category = os.path.basename(path).rsplit("-", 1)[0]
        with open(path) as f:
            by_category.setdefault(category, []).append(json.load(f)["features"])
    if len(by_category) < 2:
        raise SystemExit(f"{directory}: need CAT-I.json files of at least two categories")
    return {c: np.array(v, dtype=np.float64) for c, v in by_category.items()}


def separations(features):
    means = {c: f.mean(0) for c, f in features.items()}
    spread = np.sqrt(np.mean([((f - means[c]) ** 2).sum(1).mean() for c, f in features.items()]))
    cats = sorted(features)
    pairs = [
        (np.linalg.norm(means[a] - means[b]) / spread, a, b)
        for i, a in enumerate(cats)
        for b in cats[i + 1:]
    ]
    return sorted(pairs)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dir")
    p.add_argument("--pairs", type=int, default=5, help="how many of the closest pairs to print")
    a = p.parse_args()
    pairs = separations(load(a.dir))
    for s, x, y in pairs[: a.pairs]:
        print(f"{x}-{y} {s:.2f}")
    print(f"median over {len(pairs)} pairs {np.median([s for s, _, _ in pairs]):.2f}")


if __name__ == "__main__":
    main()
