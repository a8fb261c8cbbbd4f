"""How far apart the sketch encoder puts the categories: for each pair, the distance between the
two categories' mean Fs over the root-mean-square distance of a sketch to its own category's mean.
Below 1, a typical sketch sits nearer the other category's mean than its own spread. It also
prints how often a sketch is nearest its own category's mean (leave one out).

Reads the files of `sketchgrasp sketch encode FILE --index I --weights DIR --json DIR/CAT-I.json`
(one per sketch; any number per category). Usage:
    .venv/bin/python research/fs_separation.py DIR [--pairs N]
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
    if len(by_category) < 2 or min(len(v) for v in by_category.values()) < 2:
        raise SystemExit(f"{directory}: need CAT-I.json files of two sketches or more in each of "
                         "two categories or more")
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


def nearest_mean_accuracy(features):
    """Leave-one-out: each sketch against the category means without it."""
    sums = {c: f.sum(0) for c, f in features.items()}
    hits = total = 0
    for c, f in features.items():
        for x in f:
            def mean(o):
                if o == c:
                    return (sums[o] - x) / (len(f) - 1)
                return sums[o] / len(features[o])
            hits += min(sorted(features), key=lambda o: np.linalg.norm(x - mean(o))) == c
            total += 1
    return hits / total


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dir")
    p.add_argument("--pairs", type=int, default=5, help="how many of the closest pairs to print")
    a = p.parse_args()
    features = load(a.dir)
    pairs = separations(features)
    for s, x, y in pairs[: a.pairs]:
        print(f"{x}-{y} {s:.2f}")
    print(f"median over {len(pairs)} pairs {np.median([s for s, _, _ in pairs]):.2f}")
    print(f"nearest own mean (leave one out): {nearest_mean_accuracy(features):.2f}")


if __name__ == "__main__":
    main()
