#!/usr/bin/env bash
# The main job on small defaults, end to end: generate a tiny dataset, train DepthNet briefly,
# evaluate it (pose-scale and GT-scale metrics), and write a preview contact sheet.
# Usage: scripts/demo.sh [OUT_DIR]   (default: demo/)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-demo}
BIN=.venv/bin
export OPENBLAS_NUM_THREADS=1
echo "== 1/4 generate a tiny dataset into $OUT/data"
$BIN/stillbox-gen generate --preset tiny --seed 0 --scenes 32 --out "$OUT/data" --workers 2
echo "== 2/4 train DepthNet briefly on $OUT/data/64"
rm -rf "$OUT/run"  # a demo run starts afresh (fit refuses to overwrite a run folder)
$BIN/stillbox-train fit --data "$OUT/data/64" --out "$OUT/run" --max-steps 300 --batch-size 16 \
  --val-every 100 --workers 1 --threads 1
echo "== 3/4 evaluate on the validation split"
$BIN/stillbox-train eval --checkpoint "$OUT/run/best.pt" --data "$OUT/data/64" --split val --json "$OUT/eval.json"
echo "== 4/4 preview"
if $BIN/stillbox-gen preview --help >/dev/null 2>&1; then
  $BIN/stillbox-gen preview "$OUT/data" --out "$OUT/preview"
  echo "preview written to $OUT/preview"
fi
echo "done: dataset $OUT/data, run $OUT/run, metrics $OUT/eval.json"
echo "note: 300 CPU steps on 32 scenes only show the pipeline working; the network is barely"
echo "trained. docs/training.md ('Learning check') gives the measured learning check and its command."
