"""Re-rank a model's grasps by the score mass of the object they sit on (a test-time experiment).

Grasps whose centres lie within DIST pixels of each other (transitively) form one cluster, a
stand-in for one object. Each grasp's score is multiplied by (cluster mass / largest mass)^BETA,
where a cluster's mass is the sum of its grasps' scores (`sum`) or of their squares (`sq`). The
idea: the asked object gathers many confident grasps, a wrong one a few. Usage:
    sketchgrasp eval --data D --weights M --top-k 100 --save-predictions in.json
    python3 scripts/rerank_by_object.py in.json out.json DIST BETA sum|sq
    sketchgrasp eval --data D --predictions out.json
"""
import json
import math
import sys


def clusters(grasps, dist):
    parent = list(range(len(grasps)))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, a in enumerate(grasps):
        for j in range(i + 1, len(grasps)):
            b = grasps[j]
            if math.hypot(a["x"] - b["x"], a["y"] - b["y"]) < dist:
                parent[root(i)] = root(j)
    return [root(i) for i in range(len(grasps))]


def rerank(grasps, dist, beta, mode):
    if not grasps:
        return grasps
    labels = clusters(grasps, dist)
    mass = {}
    for g, c in zip(grasps, labels):
        s = g["score"]
        mass[c] = mass.get(c, 0.0) + (s if mode == "sum" else s * s)
    top = max(mass.values())
    for g, c in zip(grasps, labels):
        g["score"] *= (mass[c] / top) ** beta
    return sorted(grasps, key=lambda g: -g["score"])


def main():
    if len(sys.argv) != 6 or sys.argv[5] not in ("sum", "sq"):
        sys.exit(__doc__)
    src, dst, dist, beta, mode = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), sys.argv[5]
    with open(src) as f:
        preds = json.load(f)
    for entry in preds["predictions"]:
        entry["grasps"] = rerank(entry["grasps"], dist, beta, mode)
    with open(dst, "w") as f:
        json.dump(preds, f)


if __name__ == "__main__":
    main()
