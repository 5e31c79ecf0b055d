#!/usr/bin/env bash
# Stage 17 of the cart model (configs/edge_v4_stage17.toml): v9 as shipped, taken from git into
# runs/models/v9_shipped.onnx (weights recovered from the ONNX file, train/model/from_onnx.py),
# trained whole with the seed proposals in training on two fresh procedural libraries. Needs only
# the git checkout. Re-running resumes every step; DATA_ONLY=1 makes the data and stops.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
. scripts/_train_or_resume.sh
v9_from_git
fresh_set lib-train12 ds-v14-train 53 800 8,30
fresh_set lib-train13 ds-v15-train 59 600 3,22
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
train configs/edge_v4_stage17.toml runs/edge-v4h
