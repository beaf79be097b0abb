#!/usr/bin/env bash
# The main job end to end on the built-in sample data, the way a user runs it:
#   sample -> import -> curate (simulator and Comma sets apart) -> train and evaluate a small
#   ATN (started from the pretrained SegNet and backbone in weights/) and the NVIDIA baseline
#   on each -> print the comparison -> save an .rrd to look at.
# Outputs go to ./demo (or $1). Re-running skips what is already done; delete the folder to
# start over.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
A=".venv/bin/atn-data"
OUT=${1:-demo}
EPOCHS=${EPOCHS:-2}

step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }

step "1/5 built-in sample: simulator drives (Udacity form) and highway clips (Comma form)"
[ -f "$OUT/sample/sample.json" ] || $A sample --out "$OUT/sample"

step "2/5 import to MCAP"
$A -q import "$OUT/sample/udacity" "$OUT/sample/comma" --out "$OUT/recordings" --workers 2
$A info "$OUT/recordings/suburb-test-1.mcap"

step "3/5 curate: train on the desert, test on suburb and mountain; Comma by whole clips"
[ -f "$OUT/shards-sim/manifest.parquet" ] ||
  $A curate "$OUT"/recordings/{desert,suburb-test,mountain-test}-*.mcap --out "$OUT/shards-sim" \
    --min-speed 10 --test-clips '*-test-*'
if [ -f "$OUT/shards-comma/manifest.parquet" ]; then
  cat "$OUT/shards-comma/summary.txt"  # curated on an earlier run: show what it kept
else
  $A curate "$OUT"/recordings/2016-*.mcap --out "$OUT/shards-comma" --min-speed 10 \
    --max-steer-deg 500
fi

step "4/5 train and evaluate PilotNet and the ATN (from weights/pretrain-base) on both sets"
$A ablate --sim "$OUT/shards-sim" --comma "$OUT/shards-comma" --rows nvidia,base \
  --epochs "$EPOCHS" --samples-per-epoch 1200 --closed-loop-km 0.5 \
  --init-from weights/pretrain-base --out "$OUT/compare"

step "5/5 save what the ATN saw and predicted, with the curation decisions, for Rerun"
$A view "$OUT/compare/runs/sim/base" "$OUT/shards-comma" --save "$OUT/sample.rrd"

printf '\n\033[1m== done\033[0m\n'
echo "comparison: $OUT/compare/table.md"
echo "open the recording: .venv/bin/rerun $OUT/sample.rrd"
