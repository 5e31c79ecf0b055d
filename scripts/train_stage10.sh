#!/usr/bin/env bash
# Stage 10 of the cart model (configs/edge_v3_stage10.toml): stage 9 (runs/edge-v3i, made by
# scripts/train_stage9.sh when it is missing) continued on its sets plus an eighth procedural
# library (seed 21) drawn more crowded (5-28 plants per megapixel) with configs/appearance/edge.toml.
# Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage9.sh  # its data, and stage 9 itself unless DATA_ONLY=1 (kept when finished)
. scripts/_train_or_resume.sh
fresh_set lib-train8 ds-v10-train 21 1000 5,28
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
train configs/edge_v3_stage10.toml runs/edge-v3j
