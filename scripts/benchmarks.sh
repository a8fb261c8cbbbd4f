#!/usr/bin/env bash
# Reruns every benchmark and rewrites docs/benchmarks.md with one current table each: the command,
# the machine (CPU model, vector width), the date and the load it ran under. Not part of CI (it
# takes about 10-20 minutes on 2 cores). Needs the release build and, for the ONNX Runtime peer,
# the Python environment of scripts/python-env.sh (made on first use):
#   scripts/benchmarks.sh            # everything
#   DUTY_FRAMES=3000 scripts/benchmarks.sh   # more frames for the tracing overhead (default 1500)
set -euo pipefail
cd "$(dirname "$0")/.."
duty_frames="${DUTY_FRAMES:-1500}"
cargo build --release -p sketchgrasp >&2
exe=target/release/sketchgrasp
scripts/python-env.sh >/dev/null # the ONNX Runtime peer's environment, made before any timing
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
load() { cut -d' ' -f1-3 /proc/loadavg; }
stamp() { date -u +"%Y-%m-%d %H:%M UTC"; }
step() { echo "[benchmarks] $*" >&2; }

# Each bench writes its results under $out; the load is read before and after it.
run() { # NAME COMMAND...
    local name="$1"; shift
    step "$name: $*"
    echo "$(stamp)|$(load)" > "$out/$name.before"
    "$@" > "$out/$name.stdout"
    echo "$(load)" > "$out/$name.after"
}

run trunk bash -c "for s in '480 640' '720 1280'; do set -- \$s; for t in 1 2; do
    $exe bench trunk --height \$1 --width \$2 --threads \$t --vs ort --runs 9 --json $out/trunk-\$2x\$1-t\$t.json >/dev/null
done; done"
run head "$exe" bench head --model models/default --runs 5 --threads 1 --append "$out/head.md"
run sketch "$exe" bench sketch --nodes 256 --iters 200 --threads 1 --reference-iters 20
run ipc "$exe" bench ipc --samples 300 --json "$out/ipc.json"
# Across two hosts (network namespaces; needs root): skipped, and said so, otherwise.
if [ "$(id -u)" -eq 0 ]; then run hosts "$exe" bench ipc --across-hosts --samples 300; fi
run pipeline bash -c "for s in '240 320' '480 640'; do set -- \$s;
    $exe bench pipeline --height \$1 --width \$2 --frames 40 --warmup 2 --json $out/pipeline-\$2x\$1.json >/dev/null
done"
# The paper's network at 1280x720 through the process graph, then ORT's trunk alone right after.
run paper bash -c "$exe bench pipeline --height 720 --width 1280 --frames 10 --warmup 2 \
    --model-config models/paper-1280x720.toml --random-weights 1 --json $out/paper.json >/dev/null
    $exe bench trunk --height 720 --width 1280 --threads 2 --vs ort --runs 5 --json $out/paper-trunk.json >/dev/null"
# Tracing overhead within one run: /proc sampled only in alternate 2 s windows.
run trace "$exe" bench pipeline --height 240 --width 320 --frames "$duty_frames" --warmup 2 \
    --trace-duty 2 --json "$out/duty.json"

step "writing docs/benchmarks.md"
python3 - "$out" "$duty_frames" > docs/benchmarks.md <<'PY'
import json, pathlib, sys

out, duty_frames = pathlib.Path(sys.argv[1]), int(sys.argv[2])
cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
flags = next(l for l in open("/proc/cpuinfo") if l.startswith("flags")).split()
width = "AVX-512 (16 f32 lanes)" if "avx512f" in flags else "AVX2 + FMA (8 f32 lanes)" if "avx2" in flags else "SSE (4 f32 lanes)"
cores = sum(1 for l in open("/proc/cpuinfo") if l.startswith("processor"))

def j(name):
    return json.loads((out / name).read_text())

def ran(name):
    when, before = (out / f"{name}.before").read_text().strip().split("|")
    after = (out / f"{name}.after").read_text().strip()
    return f"Ran {when} on {cpu} ({cores} cores, {width}); load average {before} before, {after} after."

print("# Benchmarks\n")
print("Current figures, one table per benchmark, all from one run of `scripts/benchmarks.sh` (release")
print("build). Timings on a shared 2-core machine move with its load: compare the ratios measured side")
print("by side in one run, not absolute times across runs. History is in git.\n")

print("## ResNet-50 trunk (conv1..layer3): ours against ONNX Runtime\n")
print("Seeded random weights, the same input, the two engines interleaved (ours, ORT, ...; one warm-up,")
print("median of 9). `ratio` = our wall time / ORT's; `cpu_ratio` the same for CPU time; `max_rel_err` =")
print("max |ours − ORT| / max |ORT|. Ours runs its stride-1 3×3 convolutions by Winograd F(4×4, 3×3),")
print("its stem by a direct kernel and its GEMMs on this CPU's packed kernel where that pays; timed in")
print("the same loop, the same trunk with the 3×3 convolutions by im2col + GEMM (`3×3 by im2col`) and")
print("with every GEMM on faer, the stem by im2col (`faer GEMM`, which gives the same output bit for bit).\n")
print("```sh\nsketchgrasp bench trunk --height H --width W --threads T --vs ort --runs 9 --json FILE\n```\n")
print(ran("trunk") + "\n")
print("| input | threads | GMAC | ours ms | 3×3 by im2col ms | faer GEMM ms | ORT ms | `ratio` | `cpu_ratio` | `max_rel_err` |")
print("|---|---|---|---|---|---|---|---|---|---|")
for w, h in [(640, 480), (1280, 720)]:
    for t in [1, 2]:
        r = j(f"trunk-{w}x{h}-t{t}.json")
        print(f"| {w}×{h} | {t} | {r['gmacs']:.1f} | {r['ours_ms']:.0f} | {r['ours_im2col_ms']:.0f} | {r['ours_faer_gemm_ms']:.0f} | {r['ort_ms']:.0f} | {r['ratio']:.2f} | {r['cpu_ratio']:.2f} | {r['max_rel_err']:.1e} |")

print("\n## Grasp head of the shipped model (fusion fold, RPN, ROI head, decode)\n")
print("The shipped model's config and weights, Fc from its trunk on a synthetic scene, Fs from a sketch;")
print("at the model's input size and twice it, one thread, median of 5.\n")
print("```sh\nsketchgrasp bench head --model models/default --runs 5 --threads 1\n```\n")
print(ran("head") + "\n")
head = (out / "head.md").read_text().splitlines()
# The section's own heading and its paragraph (the command above says the same).
body = [l for l in head if not l.startswith("#") and not l.startswith("`sketchgrasp bench head")]
print("\n".join(body).strip() + "\n")

print("## Sketch encoder: one 256-node sketch, one thread\n")
print("The graph encoder's fast path (split-weight GEMMs) against its naive reference, with this core's")
print("measured f32 FMA peak as the roofline.\n")
print("```sh\nsketchgrasp bench sketch --nodes 256 --iters 200 --threads 1 --reference-iters 20\n```\n")
print(ran("sketch") + "\n")
print("```text\n" + (out / "sketch.stdout").read_text().strip() + "\n```\n")

print("## One IPC hop: iceoryx2 shared memory against a Unix-domain socket\n")
print("One publish → receive between two processes, per payload size (300 timed hops after 10 warm-up).\n")
print("```sh\nsketchgrasp bench ipc --samples 300 --json FILE\n```\n")
print(ran("ipc") + "\n")
print("| payload | iceoryx2 p50 µs | iceoryx2 p99 µs | socket p50 µs | socket p99 µs | socket / iceoryx2 (p50) |")
print("|---|---|---|---|---|---|")
for r in j("ipc.json"):
    b = r["bytes"]
    size = f"{b / 2**20:.1f} MiB" if b >= 2**20 else f"{b / 2**10:.0f} KiB" if b >= 2**10 else f"{b} B"
    print(f"| {size} | {r['ours_p50_us']:.1f} | {r['ours_p99_us']:.1f} | {r['socket_p50_us']:.1f} | {r['socket_p99_us']:.1f} | {r['socket_p50_us'] / r['ours_p50_us']:.1f}× |")

print("\n## Across two hosts: an Fc-sized message through the link tunnel, beside shared memory\n")
print("Publisher on host a to subscriber on host b: both bridges and iceoryx2's link tunnel between them, Zenoh over TCP on a veth pair between two network namespaces of this machine (one clock times both ends), one message in flight; beside it the same size in shared memory between two processes of one host, in the same run (300 timed hops each after 10 warm-up).\n")
print("```sh\nsudo sketchgrasp bench ipc --across-hosts --samples 300\n```\n")
if (out / "hosts.stdout").exists():
    print(ran("hosts") + "\n")
    print("```text\n" + (out / "hosts.stdout").read_text().strip() + "\n```\n")
else:
    print("Not run: needs root.\n")

ORDER = ["camera", "sketch_source", "sketch_encoder", "image_encoder", "grasp_detector", "grasp_executor", "end_to_end"]

def stages(doc):
    """The stages in pipeline order (the JSON object's keys are sorted)."""
    got = doc["latency_ms"]
    return [(k, got[k]) for k in ORDER if k in got] + [(k, v) for k, v in got.items() if k not in ORDER]

print("\n## Whole process graph (shipped model, synthetic camera, lock-step)\n")
print("Six processes over iceoryx2, one frame in flight; 40 frames after 2 warm-up frames. Per stage:")
print("received → published; `end_to_end`: camera published → executor published. The paper's budget")
print("is 430 ms.\n")
print("```sh\nsketchgrasp bench pipeline --height H --width W --frames 40 --warmup 2 --json FILE\n```\n")
print(ran("pipeline") + "\n")
a, b = j("pipeline-320x240.json"), j("pipeline-640x480.json")
print("| stage | 320×240 p50 / p99 ms | 640×480 p50 / p99 ms |")
print("|---|---|---|")
for (name, x), (_, y) in zip(stages(a), stages(b)):
    print(f"| {name} | {x['p50']:.1f} / {x['p99']:.1f} | {y['p50']:.1f} / {y['p99']:.1f} |")

print("\n## The paper's network at 1280×720 against ONNX Runtime's trunk alone\n")
print("The whole graph with the paper's network (`models/paper-1280x720.toml`: ResNet-50, graph")
print("encoder H = 128, RPN 512, light head 256/1024; random weights) on 1280×720 frames, then ORT's")
print("ResNet-50 trunk (conv1..layer3) at 1280×720 on 2 threads, one right after the other.\n")
print("```sh\nsketchgrasp bench pipeline --height 720 --width 1280 --frames 10 --warmup 2 --model-config models/paper-1280x720.toml --random-weights 1 --json FILE")
print("sketchgrasp bench trunk --height 720 --width 1280 --threads 2 --vs ort --runs 5 --json FILE\n```\n")
print(ran("paper") + "\n")
pa, pt = j("paper.json")["latency_ms"], j("paper-trunk.json")
print("| what | p50 ms |")
print("|---|---|")
for k in ["image_encoder", "grasp_detector", "end_to_end"]:
    print(f"| ours, {k} | {pa[k]['p50']:.0f} |")
print(f"| ORT, trunk alone | {pt['ort_ms']:.0f} |")
print(f"\nOur whole network end to end over ORT's trunk alone: **{pa['end_to_end']['p50'] / pt['ort_ms']:.2f}×** (goal ≤ 1.15×).")

print("\n## Tracing overhead: frames traced and untraced in one run\n")
print("All that `--trace` adds to a run is the collector thread reading `/proc` 4 times a second")
print("(the stamps are the ones every message carries). `--trace-duty 2` samples only in alternate 2 s")
print(f"windows of one {duty_frames}-frame run at 320×240, so traced and untraced frames share the load;")
print("frames that span a switch are left out. The goal is ≤ 1 % on end to end p50.\n")
print(f"```sh\nsketchgrasp bench pipeline --height 240 --width 320 --frames {duty_frames} --warmup 2 --trace-duty 2 --json FILE\n```\n")
print(ran("trace") + "\n")
d = j("duty.json")["trace_duty"]
print("| windows | frames | end to end p50 ms | p99 ms |")
print("|---|---|---|---|")
for k in ["traced", "untraced"]:
    print(f"| {k} | {d[k]['frames']} | {d[k]['p50']:.2f} | {d[k]['p99']:.2f} |")
print(f"\nΔ p50 (traced against untraced): {d['delta_p50_pct']:+.2f} %.")
PY
step "done: docs/benchmarks.md"
