#!/usr/bin/env python3
"""Measures `sketchgrasp station`: end-to-end latency (camera published -> executor published,
p50/p99 of the last 50 outcomes) without and then with a headless Chromium showing the page, and
the time from posting a sketch to the first detections computed with it (the station's
`first_grasp_ms`, publish -> detections received).

    python3 scripts/station_measure.py [--exe target/release/sketchgrasp] [--settle 20] [-- STATION ARGS]

Standard library only; Chromium from Debian (`scripts/setup.sh`).
"""

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request


def banana(shift=0.0):
    """A crescent with a stem, in canvas pixels (the browser test draws the same shape)."""
    def arc(r, a0, a1, n):
        return [[180 + r * math.cos(math.radians(a0 + (a1 - a0) * i / n)) + shift,
                 120 + r * math.sin(math.radians(a0 + (a1 - a0) * i / n))] for i in range(n + 1)]
    body = arc(150, 160, 20, 24) + arc(105, 25, 155, 20)
    body.append(body[0])
    return {"word": "banana", "strokes": [body, [[39, 111], [30, 95], [22, 80]]]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--exe", default="target/release/sketchgrasp")
    ap.add_argument("--settle", type=float, default=20.0, help="seconds per condition")
    ap.add_argument("--sends", type=int, default=5)
    ap.add_argument("rest", nargs="*", help="extra `sketchgrasp station` arguments")
    a = ap.parse_args()

    tmp = tempfile.mkdtemp(prefix="station-measure-")
    out = open(os.path.join(tmp, "stdout"), "w+")
    err = open(os.path.join(tmp, "stderr"), "w")
    station = subprocess.Popen([a.exe, "station", "--port", "0", "--foxglove-port", "0", *a.rest],
                               stdout=out, stderr=err)
    browser = None
    try:
        url = None
        for _ in range(600):
            out.seek(0)
            lines = [l for l in out.read().splitlines() if l.startswith("station: ")]
            if lines:
                url = lines[0][len("station: "):]
                break
            if station.poll() is not None:
                sys.exit(f"station exited {station.returncode}; see {tmp}/stderr")
            time.sleep(0.5)
        base, token = url.split("/?token=")

        def call(path, body=None):
            req = urllib.request.Request(base + path, headers={"X-Station-Token": token},
                                         data=None if body is None else json.dumps(body).encode())
            with urllib.request.urlopen(req, timeout=30) as r:
                return json.load(r)

        def e2e():
            l = call("/api/state")["latency_ms"].get("end_to_end", {})
            return l.get("p50"), l.get("p99")

        def send_and_time(i):
            qid = call("/api/sketch", banana(shift=float(i)))["query_id"]
            for _ in range(600):
                q = call("/api/state")["query"]
                if q and q["id"] == qid and q["first_grasp_ms"] is not None:
                    return q["first_grasp_ms"]
                time.sleep(0.05)
            return None

        send_and_time(0)
        time.sleep(a.settle)
        without = e2e()
        firsts = [send_and_time(i + 1) for i in range(a.sends)]
        time.sleep(a.settle)
        without_after = e2e()

        profile = tempfile.mkdtemp(prefix="station-measure-chromium-")
        browser = subprocess.Popen(
            ["/usr/bin/chromium", "--headless", "--no-sandbox", "--disable-gpu",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--no-first-run", "--disable-quic", f"--user-data-dir={profile}",
             "--remote-debugging-port=0", url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(a.settle)
        with_browser = e2e()
        firsts_browser = [send_and_time(a.sends + i + 1) for i in range(a.sends)]
        time.sleep(a.settle)
        with_browser_after = e2e()
        state = call("/api/state")
        print(json.dumps({
            "end_to_end_ms_without_browser": {"p50": without[0], "p99": without[1],
                                              "after_sends": without_after},
            "end_to_end_ms_with_browser": {"p50": with_browser[0], "p99": with_browser[1],
                                           "after_sends": with_browser_after},
            "send_to_first_grasp_ms_without_browser": firsts,
            "send_to_first_grasp_ms_with_browser": firsts_browser,
            "latency_ms": state["latency_ms"],
            "frames_seen": state["frames_seen"],
            "outcomes_seen": state["outcomes_seen"],
        }, indent=2))
    finally:
        if browser:
            browser.terminate()
            browser.wait()
        station.send_signal(signal.SIGINT)
        station.wait(timeout=60)


if __name__ == "__main__":
    main()
