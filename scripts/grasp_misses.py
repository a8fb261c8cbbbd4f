#!/usr/bin/env python3
"""Why the top grasp of each query missed: an independent reading of `eval --save-predictions`.

    sketchgrasp eval --data evaldata --split synthetic-testA --save-predictions preds.json
    python3 scripts/grasp_misses.py evaldata preds.json [CATEGORY]

Each query's top grasp is scored as the evaluator does (rotated Jaccard > 0.25 and angle < 30°
with a ground-truth grasp of the asked object) and, when it misses, put in one class:

- other object: it overlaps no grasp of the asked object but one of another object;
- nowhere: it overlaps no ground-truth grasp at all;
- off the axis: it overlaps a grasp of the asked object with Jaccard > 0.25 but turned 30° or more;
- off the place: its best Jaccard with the asked object's grasps is 0.25 or less.

Standard library only; the polygons are clipped with Sutherland-Hodgman.
"""

import collections
import json
import math
import re
import sys


def corners(x, y, w, h, theta_deg):
    # The image's y axis points down, so a grasp's angle turns the other way on screen.
    c, s = math.cos(math.radians(-theta_deg)), math.sin(math.radians(-theta_deg))
    return [
        (x + dx * c - dy * s, y + dx * s + dy * c)
        for dx, dy in ((-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2))
    ]


def signed_area(p):
    return sum(p[i][0] * p[i - 1][1] - p[i - 1][0] * p[i][1] for i in range(len(p))) / 2


def clockwise(p):
    return p if signed_area(p) < 0 else p[::-1]


def clip(subject, clipper):
    out = subject
    for i in range(len(clipper)):
        a, b = clipper[i - 1], clipper[i]
        if not out:
            break

        def inside(p):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0

        def cross(p, q):
            (x1, y1), (x2, y2), (x3, y3), (x4, y4) = p, q, a, b
            d = (x1 - x2) * (y3 - y4) - (y1 - y2) * (x3 - x4)
            if abs(d) < 1e-12:
                return q
            t = ((x1 - x3) * (y3 - y4) - (y1 - y3) * (x3 - x4)) / d
            return (x1 + t * (x2 - x1), y1 + t * (y2 - y1))

        pts, out = out, []
        for j in range(len(pts)):
            p, q = pts[j - 1], pts[j]
            if inside(q):
                if not inside(p):
                    out.append(cross(p, q))
                out.append(q)
            elif inside(p):
                out.append(cross(p, q))
    return out


def jaccard(p, q):
    p, q = clockwise(p), clockwise(q)
    inter = clip(p, q)
    ia = abs(signed_area(inter)) if len(inter) >= 3 else 0.0
    return ia / (abs(signed_area(p)) + abs(signed_area(q)) - ia + 1e-9)


def edge_angle(c):
    (x0, y0), (x1, y1) = c[0], c[1]
    return math.degrees(math.atan2(y1 - y0, x1 - x0))


def angle_apart(a, b):
    d = abs(a - b) % 180
    return min(d, 180 - d)


def ground_truth(data, image):
    with open(f"{data}/Annotations/{image}.xml") as f:
        xml = f.read()
    names = {int(i): n for n, i in re.findall(r"<name>(\w+)</name>.*?<index>(\d+)</index>", xml, re.S)}
    grasps = collections.defaultdict(list)
    with open(f"{data}/Grasps/{image}.txt") as f:
        for line in f:
            v = line.split()
            if len(v) >= 9:
                grasps[int(v[8])].append([(float(v[k]), float(v[k + 1])) for k in range(0, 8, 2)])
    return names, grasps


def classify(data, query):
    names, grasps = ground_truth(data, query["image"])
    top = query["grasps"][0]
    box = corners(top["x"], top["y"], top["w"], top["h"], top["theta_deg"])
    angle = edge_angle(box)
    mine = [r for o, n in names.items() if n == query["category"] for r in grasps[o]]
    best_j, best_apart = 0.0, None
    for r in mine:
        j = jaccard(box, r)
        apart = angle_apart(angle, edge_angle(r))
        if j > 0.25 and apart < 30:
            return "hit"
        if j > best_j:
            best_j, best_apart = j, apart
    if best_j > 0.25:
        return "off the axis"
    if best_j > 0:
        return "off the place"
    others = [r for o, n in names.items() if n != query["category"] for r in grasps[o]]
    if any(jaccard(box, r) > 0 for r in others):
        return "other object"
    return "nowhere"


def main():
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    data, preds = sys.argv[1], sys.argv[2]
    only = sys.argv[3] if len(sys.argv) == 4 else None
    with open(preds) as f:
        queries = json.load(f)["predictions"]
    table = collections.defaultdict(collections.Counter)
    for q in queries:
        if q["grasps"] and (only is None or q["category"] == only):
            table[q["category"]][classify(data, q)] += 1
    kinds = ["hit", "other object", "nowhere", "off the axis", "off the place"]
    print("| category | queries | " + " | ".join(kinds) + " |")
    print("|---|---|" + "---|" * len(kinds))
    for c in sorted(table):
        n = sum(table[c].values())
        print(f"| {c} | {n} | " + " | ".join(str(table[c][k]) for k in kinds) + " |")


if __name__ == "__main__":
    main()
