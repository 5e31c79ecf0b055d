#!/usr/bin/env bash
# Stage 7 of the cart model (configs/edge_v3_stage7.toml): stage 6 (runs/edge-v3f, made by
# scripts/train_stage6.sh from the shipped ONNX file when it is missing) trained twice as long
# again at a lower rate, on its two sets plus a fifth procedural library (seed 4) drawn with the
# wide ranges and the first library (seed 0) with the randomised ones. Also makes the hard
# validation set (data/ds-val-hard: the second training library, the `hard` preset, a seed no
# other set uses) that chooses the exported score threshold. Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage6.sh
[ -f data/lib-train5/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train5 --templates 60 --backgrounds 16 --seed 4
[ -f data/lib-train/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train --templates 60 --backgrounds 16 --seed 0
[ -f data/ds-v7-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train5 --out data/ds-v7-train -n 1000 \
    --seed 7 --background-pool 8 --appearance configs/appearance/wide.toml --density 3,22
[ -f data/ds-v7r-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train --out data/ds-v7r-train -n 600 \
    --seed 9 --background-pool 8 --appearance randomised --density 3,20
[ -f data/ds-val-hard/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train2 --out data/ds-val-hard -n 60 \
    --seed 5100 --background-pool 3 --appearance hard --density 10,24   # chooses the score threshold, never trained on
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
if [ -f runs/edge-v3g/model_final.pt ]; then exit 0; fi
if ls runs/edge-v3g/checkpoints/step_*.pt >/dev/null 2>&1; then
  $BIN/nutsedge train --resume runs/edge-v3g
else
  $BIN/nutsedge train --config configs/edge_v3_stage7.toml --run-dir runs/edge-v3g
fi
