#!/usr/bin/env bash
# Soak run (not in CI): the demo graph at full rate for DURATION seconds (default 3600) with a
# sketch change every 10 frames and one random kill -9 a minute of a stage; prints each process's RSS and
# the run's /dev/shm file count at the start and the end. Needs the release build:
#   cargo build --release -p sketchgrasp && scripts/soak.sh 3600
set -euo pipefail
cd "$(dirname "$0")/.."
duration="${1:-3600}"
exe=target/release/sketchgrasp
prefix="sgsoak_$$_"
dir="$(mktemp -d)"
launcher=""
trap 'kill -INT "$launcher" 2>/dev/null || true; wait "$launcher" 2>/dev/null || true; rm -rf "$dir"' EXIT
# The demo graph, unlimited frames, a new sketch every 10 frames, a fixed prefix.
"$exe" demo --print-graph --model "$PWD/models/default" \
    | sed -e "s/^prefix = \"auto\"/prefix = \"$prefix\"/" \
          -e 's/"--frames", "[0-9]*"/"--frames", "0"/' -e 's/"--every", "[0-9]*"/"--every", "10"/' \
    > "$dir/graph.toml"
# The run's own copy of the binary, so that a rebuild during the hour changes nothing.
cp "$exe" "$dir/sketchgrasp"
sed -i "s|^search_path = .*|search_path = [\"$dir\"]|" "$dir/graph.toml"
"$exe" launch "$dir/graph.toml" > "$dir/launch.log" 2>&1 &
launcher=$!
nodes=(camera sketch-encoder image-encoder grasp-detector grasp-executor)
# The demo graph's sketch source is `restart = "never"` (it owns the frame count): not a victim.
pid_of() { pgrep -f -- "--service $1 -- --prefix $prefix" | head -1; }
report() {
    # The frame rate over the last 10 s, from `top` (it reads the outcomes' stamps).
    rate="$("$dir/sketchgrasp" top --prefix "$prefix" --once --json --listen-s 10 2>/dev/null \
        | python3 -c 'import json, sys; d = json.load(sys.stdin); print("%.2f frames/s" % (d["frames"] / max(d["window_s"], 1e-9)))' \
        || echo "rate unknown")"
    echo "== $1 (t=$SECONDS s): $rate"
    for n in "${nodes[@]}"; do
        p="$(pid_of "$n" || true)"
        [ -n "$p" ] && echo "  $n pid $p RSS $(awk '/VmRSS/ {print $2, $3}' "/proc/$p/status" 2>/dev/null)"
    done
    echo "  /dev/shm files of the run: $(ls /dev/shm | grep -c "$prefix" || true)"
}
sleep 30
report start
start=$SECONDS
last_report=$SECONDS
while (( SECONDS - start < duration )); do
    sleep 60
    if (( SECONDS - last_report >= 600 )); then
        report "t=$((SECONDS - start)) s"
        last_report=$SECONDS
    fi
    victim="${nodes[RANDOM % ${#nodes[@]}]}"
    p="$(pid_of "$victim" || true)"
    [ -n "$p" ] && kill -9 "$p" && echo "kill -9 $victim ($p) at t=$SECONDS s"
done
sleep 5
report end
kill -INT "$launcher"; wait "$launcher" || true
echo "after shutdown: $(ls /dev/shm | grep -c "$prefix" || true) /dev/shm file(s) of the run"
grep -c 'restarting in' "$dir/launch.log" | sed 's/^/restarts: /'
