#!/usr/bin/env bash
# Stage 14 of the cart model (configs/edge_v4_stage14.toml): stage 12 (runs/edge-v4c, made by
# scripts/train_stage12.sh when it is missing) plus the plant-centre map, trained alone on its
# frozen features, on stage 13's sets. Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage12.sh  # its data, and stage 12 itself (the start) unless DATA_ONLY=1
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v4_stage14.toml runs/edge-v4e
