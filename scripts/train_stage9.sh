#!/usr/bin/env bash
# Stage 9 of the cart model (configs/edge_v3_stage9.toml): stage 8 (runs/edge-v3h, made by
# scripts/train_stage8.sh when it is missing) continued on its newer sets plus a seventh procedural
# library (seed 9): one set drawn with configs/appearance/edge.toml and one of hard negatives
# (configs/appearance/negatives.toml: shadowed turf, 0-4 plants an image). Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage8.sh  # its data, and stage 8 itself unless DATA_ONLY=1 (kept when finished)
[ -f data/lib-train7/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train7 --templates 60 --backgrounds 24 --seed 9
[ -f data/ds-v9-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train7 --out data/ds-v9-train -n 1000 \
    --seed 9 --background-pool 8 --appearance configs/appearance/edge.toml --density 3,24
[ -f data/ds-v9n-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train7 --out data/ds-v9n-train -n 400 \
    --seed 19 --background-pool 8 --appearance configs/appearance/negatives.toml --density 0,4
# Two more hard validation fields from two more validation libraries (seeds 11, 12), used nowhere else, 0.7 m
# wide (wider than the camera's view: nothing reflected past their sides).
for k in 3 4; do
  [ -f data/lib-val$k/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-val$k --templates 24 --backgrounds 8 --seed $((8 + k))
  [ -f data/field-val-hard$((k + 2))/field.json ] || $BIN/nutsedge synth field --out data/field-val-hard$((k + 2)) --length-m 16 \
      --density 10 --lighting 0.3 --library data/lib-val$k --seed $((4262 + k)) --appearance hard
done
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v3_stage9.toml runs/edge-v3i
