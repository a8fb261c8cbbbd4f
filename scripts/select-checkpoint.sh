#!/usr/bin/env bash
# Picks a training run's checkpoint on the selection world, never on the reported evaluation data:
# `evalsel` (seed 901, 60 scenes), asked once with the human validation sketches and once with
# generated train-split sketches. Each kept checkpoint from FROM_ITER on is scored by the mean of
# the two R@1; the best is printed last.
#
#   scripts/select-checkpoint.sh RUN_DIR [FROM_ITER]      (RUN_DIR from `train --keep-checkpoints`)
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:?usage: scripts/select-checkpoint.sh RUN_DIR [FROM_ITER]}
from=${2:-3000}
bin=target/release/sketchgrasp
[ -x "$bin" ] || cargo build --release -p sketchgrasp
sel=${SELECTION_DATA:-evalsel}
if [ ! -d "$sel" ]; then
  "$bin" world generate --out "$sel" --scenes 60 --seed 901 --width 320 --height 240 --test-fraction 1
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
r1() { # R@1 of checkpoint $1 asked with split $2
  "$bin" eval --data "$sel" --split "$2" --weights "$1" --json "$tmp/r.json" > /dev/null
  jq '."R@1"' "$tmp/r.json"
}
echo "| checkpoint | human validation R@1 | synthetic-train R@1 | mean |"
echo "|---|---|---|---|"
best="" best_mean=-1
for ck in "$run"/iter-*/; do
  ck=${ck%/}
  it=$((10#${ck##*iter-}))
  (( it >= from )) || continue
  h=$(r1 "$ck" validation)
  s=$(r1 "$ck" synthetic-train)
  mean=$(jq -n "($h + $s) / 2")
  printf "| %s | %.3f | %.3f | %.3f |\n" "${ck##*/}" "$h" "$s" "$mean"
  if jq -e -n "$mean > $best_mean" > /dev/null; then
    best=$ck best_mean=$mean
  fi
done
[ -n "$best" ] || { echo "no checkpoint from iteration $from in $run" >&2; exit 1; }
echo "best: $best (mean R@1 $best_mean)"
