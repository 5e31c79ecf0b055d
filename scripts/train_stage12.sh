#!/usr/bin/env bash
# Stage 12 of the cart model (configs/edge_v4_stage12.toml): v7 (runs/edge-v4b, made by
# scripts/train_stage11.sh when it is missing) continued on fresh data: a ninth procedural
# library (seed 41) drawn crowded (8-30 plants per megapixel) with configs/appearance/edge.toml,
# beside stage 10's two newest sets. Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage11.sh  # its data, and stage 11 itself (the start) unless DATA_ONLY=1
. scripts/_train_or_resume.sh
fresh_set lib-train9 ds-v11-train 41 1200 8,30
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
train configs/edge_v4_stage12.toml runs/edge-v4c
