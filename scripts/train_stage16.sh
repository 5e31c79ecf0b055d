#!/usr/bin/env bash
# Stage 16 of the cart model (configs/edge_v4_stage16.toml): stage 15 (runs/edge-v4f, made by
# scripts/train_stage15.sh when it is missing) trained whole with the seed proposals in training,
# on stage 15's sets plus a fresh crowded set (an eleventh procedural library, seed 47).
# Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage15.sh  # its data, and stage 15 itself (the start) unless DATA_ONLY=1
[ -f data/lib-train11/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train11 --templates 60 --backgrounds 24 --seed 47
[ -f data/ds-v13-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train11 --out data/ds-v13-train -n 1200 \
    --seed 47 --background-pool 8 --appearance configs/appearance/edge.toml --density 8,30
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v4_stage16.toml runs/edge-v4g
