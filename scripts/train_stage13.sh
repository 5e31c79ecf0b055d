#!/usr/bin/env bash
# Stage 13 of the cart model (configs/edge_v4_stage13.toml): v7 (runs/edge-v4b, made by
# scripts/train_stage11.sh when it is missing) plus the plant-centre map, trained alone on v7's
# frozen features, on stage 11's sets and stage 12's fresh set (made by scripts/train_stage12.sh
# with DATA_ONLY=1). Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage11.sh  # its data, and stage 11 itself (the start) unless DATA_ONLY=1
DATA_ONLY=1 scripts/train_stage12.sh  # the fresh set stage 12 adds (not stage 12 itself)
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v4_stage13.toml runs/edge-v4d
