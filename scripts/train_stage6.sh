#!/usr/bin/env bash
# Stage 6 of the cart model (configs/edge_v3_stage6.toml): from v3, the model shipped until
# 2026-12-20 (taken from git into runs/models/v3_shipped.onnx; its weights recovered from the ONNX
# file, BatchNorm frozen; train/model/from_onnx.py), so it needs only the git checkout, no earlier
# run folder. Makes its two
# libraries and sets (wide appearance), then trains runs/edge-v3f, resuming from its newest
# checkpoint when there is one. Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
mkdir -p data runs/models
[ -f runs/models/v3_shipped.onnx ] || git show 249c316:edge/models/nutsedge_edge.onnx > runs/models/v3_shipped.onnx
[ -f data/lib-train4/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train4 --templates 60 --backgrounds 16 --seed 3
[ -f data/lib-train2/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train2 --templates 60 --backgrounds 16 --seed 1
[ -f data/ds-v5-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train4 --out data/ds-v5-train -n 1000 \
    --seed 3 --background-pool 8 --appearance configs/appearance/wide.toml --density 3,22
[ -f data/ds-v5b-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train2 --out data/ds-v5b-train -n 600 \
    --seed 6 --background-pool 8 --appearance configs/appearance/wide.toml --density 3,22
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v3_stage6.toml runs/edge-v3f
