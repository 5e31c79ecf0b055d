#!/usr/bin/env bash
# Stage 16 of the cart model (configs/edge_v4_stage16.toml): stage 15 (runs/edge-v4f, made by
# scripts/train_stage15.sh when it is missing) trained whole with the seed proposals in training,
# on stage 15's sets plus a fresh crowded set (an eleventh procedural library, seed 47).
# Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage15.sh  # its data, and stage 15 itself (the start) unless DATA_ONLY=1
. scripts/_train_or_resume.sh
fresh_set lib-train11 ds-v13-train 47 1200 8,30
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
train configs/edge_v4_stage16.toml runs/edge-v4g
