#!/usr/bin/env python3
"""Independent check of a sketchgrasp Chrome trace (`--trace FILE.json`), with Python's json only.

Usage: trace_check.py FILE.json [--min-pids N]

Checks: the clock is named; at least N distinct pids carry slices and each has a process_name;
every slice of a frame lies inside that frame's camera -> executor span; every flow has one
start and one end, in order, and each flow event sits inside a slice of its own thread;
timestamps never go backwards on a track; CPU% and RSS counters exist per process.
Prints one summary line, exits 1 naming the first problem.
"""
import json
import sys
from collections import defaultdict

EPS = 1e-3  # microseconds: the file's times are ns / 1000 as floats


def fail(msg):
    print(f"trace check FAILED: {msg}")
    sys.exit(1)


def main():
    args = sys.argv[1:]
    if not args:
        fail("usage: trace_check.py FILE.json [--min-pids N]")
    path = args[0]
    min_pids = int(args[args.index("--min-pids") + 1]) if "--min-pids" in args else 5
    with open(path) as f:
        doc = json.load(f)
    if doc.get("otherData", {}).get("clock") != "CLOCK_MONOTONIC":
        fail("otherData.clock does not name CLOCK_MONOTONIC")
    events = doc["traceEvents"]
    names = {e["pid"]: e["args"]["name"] for e in events
             if e["ph"] == "M" and e["name"] == "process_name"}
    slices = [e for e in events if e["ph"] == "X"]
    pids = {e["pid"] for e in slices}
    if len(pids) < min_pids:
        fail(f"{len(pids)} pids carry slices, want at least {min_pids}")
    for p in pids:
        if p not in names or not names[p]:
            fail(f"pid {p} has slices but no process_name")
        if p <= 0:
            fail(f"pid {p} is not a process id")
    # Per track, in file order: never backwards.
    last = {}
    for e in events:
        if e["ph"] == "M":
            continue
        key = (e["pid"], e.get("tid"))
        if e["ts"] < last.get(key, float("-inf")):
            fail(f"track {key}: ts {e['ts']} after {last[key]}")
        last[key] = e["ts"]
    # Frames: the camera slice opens the span, the executor slice closes it.
    frames = defaultdict(list)
    for e in slices:
        if "frame" in e.get("args", {}):
            frames[e["args"]["frame"]].append(e)
    if not frames:
        fail("no slice names a frame")
    for seq, group in frames.items():
        cam = [e for e in group if e["name"] == "camera"]
        exe = [e for e in group if e["name"] == "grasp_executor"]
        if len(cam) != 1 or len(exe) != 1:
            fail(f"frame {seq}: {len(cam)} camera and {len(exe)} executor slices, want one each")
        start, end = cam[0]["ts"], exe[0]["ts"] + exe[0]["dur"]
        for e in group:
            if e["ts"] < start - EPS or e["ts"] + e["dur"] > end + EPS:
                fail(f"frame {seq}: {e['name']} [{e['ts']}, {e['ts'] + e['dur']}] "
                     f"outside its span [{start}, {end}]")
    # Flows: one start, one end, bound inside a slice of the same thread.
    by_thread = defaultdict(list)
    for e in slices:
        by_thread[(e["pid"], e["tid"])].append((e["ts"], e["ts"] + e["dur"]))
    flows = defaultdict(list)
    for e in events:
        if e["ph"] in ("s", "t", "f"):
            flows[e["id"]].append(e)
            inside = any(a - EPS <= e["ts"] <= b + EPS for a, b in by_thread[(e["pid"], e["tid"])])
            if not inside:
                fail(f"flow {e['id']} event {e['ph']} at {e['ts']} is in no slice of its thread")
    if not flows:
        fail("no flow events")
    for fid, group in flows.items():
        starts = [e for e in group if e["ph"] == "s"]
        ends = [e for e in group if e["ph"] == "f"]
        if len(starts) != 1 or len(ends) != 1:
            fail(f"flow {fid}: {len(starts)} starts and {len(ends)} ends, want one each")
        if starts[0]["ts"] > ends[0]["ts"] + EPS:
            fail(f"flow {fid} ends before it starts")
    counters = defaultdict(set)
    for e in events:
        if e["ph"] == "C":
            counters[e["name"]].add(e["pid"])
    for c in ("cpu %", "rss MiB"):
        if len(counters[c]) < min_pids:
            fail(f"counter {c!r} on {len(counters[c])} processes, want at least {min_pids}")
    named = sorted(names[p] for p in pids)
    print(f"trace ok: {len(pids)} processes ({', '.join(named)}), {len(frames)} frames, "
          f"{len(slices)} slices, {len(flows)} flows")


if __name__ == "__main__":
    main()
