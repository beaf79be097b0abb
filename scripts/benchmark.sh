#!/usr/bin/env bash
# The benchmark table, end to end, as the README's results give it:
#   sample --preset benchmark -> import -> curate (simulator and Comma sets apart) ->
#   pretrain (SegNet and backbone on rendered scenery, as the paper pretrains SegNet) ->
#   ablate --preset benchmark --init-from the pretrain run (constant, NVIDIA from scratch and
#   the full ATN, seeds 0-4, 5 km of closed loop per track and seed, each also on the
#   validation roads) -> table.md with mean±sd, the targets and their bootstrap intervals.
# Outputs go to ./bench (or $1). Re-running skips what is already done (ablate reuses finished
# rows); delete the folder to start over. Extra arguments after the folder go to ablate.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
A=".venv/bin/atn-data"
OUT=${1:-bench}
shift || true

step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }

step "1/5 benchmark sample: 24 desert laps by six drivers, 10 minutes of test driving per test track by four drivers, validation roads, 8 Comma clips"
[ -f "$OUT/sample/sample.json" ] || $A sample --preset benchmark --out "$OUT/sample"

step "2/5 import to MCAP"
$A -q import "$OUT/sample/udacity" "$OUT/sample/comma" --out "$OUT/recordings" --workers 2

step "3/5 curate: train on the desert, test on suburb and mountain; Comma by whole clips"
[ -f "$OUT/shards-sim/manifest.parquet" ] ||
  $A -q curate "$OUT"/recordings/{desert,suburb-test,mountain-test}-*.mcap --out "$OUT/shards-sim" \
    --min-speed 10 --test-clips '*-test-*'
# The validation roads, all in test: what every choice of the benchmark is judged on.
[ -f "$OUT/shards-val/manifest.parquet" ] ||
  $A -q curate "$OUT"/recordings/*-val-*.mcap --out "$OUT/shards-val" --min-speed 10 \
    --test-clips '*-val-*'
[ -f "$OUT/shards-comma/manifest.parquet" ] ||
  $A -q curate "$OUT"/recordings/2016-*.mcap --out "$OUT/shards-comma" --min-speed 10 \
    --max-steer-deg 500
cat "$OUT/shards-comma/summary.txt"

step "4/5 pretrain SegNet and the ATN's backbone on rendered scenery (never a test drive's road)"
[ -f "$OUT/pretrain/model.safetensors" ] ||
  $A pretrain --out "$OUT/pretrain" --eval-shards "$OUT/shards-sim"

step "5/5 ablate --preset benchmark: constant, NVIDIA and the ATN over seeds 0-4, also on the validation roads"
$A ablate --preset benchmark --sim "$OUT/shards-sim" --comma "$OUT/shards-comma" \
  --init-from "$OUT/pretrain" --val "$OUT/shards-val" --val-closed-loop-km 1 --out "$OUT/table" "$@"

printf '\n\033[1m== done\033[0m\n'
echo "table: $OUT/table/table.md (each seed's in $OUT/table/seed-N/)"
