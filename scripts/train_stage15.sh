#!/usr/bin/env bash
# Stage 15 of the cart model (configs/edge_v4_stage15.toml): stage 14 (runs/edge-v4e, made by
# scripts/train_stage14.sh when it is missing) trained whole on stage 12's sets plus a fresh
# crowded set (a tenth procedural library, seed 43). Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage14.sh  # its data, and stage 14 itself (the start) unless DATA_ONLY=1
. scripts/_train_or_resume.sh
fresh_set lib-train10 ds-v12-train 43 1200 8,30
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
train configs/edge_v4_stage15.toml runs/edge-v4f
