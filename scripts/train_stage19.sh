#!/usr/bin/env bash
# Stage 19 of the cart model (configs/edge_v4_stage19.toml): v9 as shipped, taken from git into
# runs/models/v9_shipped.onnx (weights recovered from the ONNX file, train/model/from_onnx.py),
# with the mask predictor's stride-4 path (model.mask_fine); only the mask predictor and that
# path train, on stage 18's two sets. Needs only the git checkout.
# Re-running resumes every step; DATA_ONLY=1 makes the data and stops.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
. scripts/_train_or_resume.sh
v9_from_git
fresh_set lib-train14 ds-v16-train 61 800 15,35 configs/appearance/small.toml
fresh_set lib-train12 ds-v14-train 53 800 8,30
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
train configs/edge_v4_stage19.toml runs/edge-v4j
