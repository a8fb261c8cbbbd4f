#!/usr/bin/env bash
# Runs every fuzz target for SECONDS each (default 120) from the seed corpora in fuzz/seeds/,
# printing each target's executions and whether it crashed. Needs the nightly toolchain and
# cargo-fuzz (`cargo install cargo-fuzz`). Not part of CI: see docs/fuzzing.md. The 30 s per-input
# timeout leaves room for a machine busy with other work (the slowest seeds take milliseconds).
set -u
cd "$(dirname "$0")"
secs="${1:-120}"
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=(quickdraw_ndjson quickdraw_bin stroke_json safetensors model_toml mcap_reader launch_toml dataset_readers sketch_query station_request)
fi
cargo +nightly fuzz build -O >/dev/null 2>&1 || { echo "build failed"; exit 1; }
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    cp -n seeds/"$t"/* "corpus/$t/" 2>/dev/null || true
    log="$(mktemp)"
    cargo +nightly fuzz run -O "$t" "corpus/$t" -- -max_total_time="$secs" -max_len=65536 \
        -rss_limit_mb=2048 -timeout=30 >"$log" 2>&1
    rc=$?
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
    if [ -z "$execs" ]; then
        execs=$(grep -oE '^#[0-9]+' "$log" | tail -1 | tr -d '#')
    fi
    echo "$t: exit $rc, ${execs:-?} executions in ${secs}s, $(ls "artifacts/$t" 2>/dev/null | wc -l) artifact(s)"
    if [ $rc -ne 0 ]; then tail -40 "$log"; fi
    rm -f "$log"
done
