#!/usr/bin/env bash
# Stage 10 of the cart model (configs/edge_v3_stage10.toml): stage 9 (runs/edge-v3i, made by
# scripts/train_stage9.sh when it is missing) continued on its sets plus an eighth procedural
# library (seed 21) drawn more crowded (5-28 plants per megapixel) with configs/appearance/edge.toml.
# Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage9.sh  # its data, and stage 9 itself unless DATA_ONLY=1 (kept when finished)
[ -f data/lib-train8/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train8 --templates 60 --backgrounds 24 --seed 21
[ -f data/ds-v10-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train8 --out data/ds-v10-train -n 1000 \
    --seed 21 --background-pool 8 --appearance configs/appearance/edge.toml --density 5,28
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v3_stage10.toml runs/edge-v3j
