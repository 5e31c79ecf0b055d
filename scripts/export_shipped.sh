#!/usr/bin/env bash
# The shipped model file, edge/models/nutsedge_edge.onnx (v9.1): v9's weights read back from an
# ONNX file that carries them (the shipped file itself, or v9's: `git show
# f4acb1d:edge/models/nutsedge_edge.onnx`) with v9's training config, exported with v9's inference
# settings and the graph's score floor at the edge's threshold (0.75), its own-test-set evaluation
# in the contract. Needs data/ds-test-own (scripts/eval_data.sh).
#   SRC=FILE.onnx OUT=FILE.onnx FLOOR=0.6 scripts/export_shipped.sh   # another source, target or floor
set -euo pipefail
cd "$(dirname "$0")/.."
B=.venv/bin
SRC=${SRC:-edge/models/nutsedge_edge.onnx}
OUT=${OUT:-runs/models/nutsedge_edge_export.onnx}
FLOOR=${FLOOR:-0.75}
mkdir -p "$(dirname "$OUT")" runs/models
export_to() {  # export_to OUT [--eval-json FILE]
  $B/nutsedge export "$SRC" --config configs/edge_v4_stage15.toml --out "$1" "${@:2}" \
    --detections-per-img 24 --box-score-thresh "$FLOOR" --score-threshold 0.75 --seed-peaks 24
}
export_to runs/models/export_without_eval.onnx
$B/nutsedge eval runs/models/export_without_eval.onnx --data data/ds-test-own/annotations.json \
  --out runs/models/export_eval_ds-test-own.json
export_to "$OUT" --eval-json runs/models/export_eval_ds-test-own.json
echo "written $OUT"
