#!/usr/bin/env bash
# Stage 11 of the cart model (configs/edge_v4_stage11.toml): v6 (runs/edge-v3i, made by
# scripts/train_stage9.sh when it is missing) with the stride-8 detail map for the mask and
# centre heads, on stage 10's sets (made by scripts/train_stage10.sh with DATA_ONLY=1).
# Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage9.sh  # its data, and stage 9 itself (the start) unless DATA_ONLY=1
DATA_ONLY=1 scripts/train_stage10.sh  # the sets stage 10 adds (not stage 10 itself)
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v4_stage11.toml runs/edge-v4b
