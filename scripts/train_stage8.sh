#!/usr/bin/env bash
# Stage 8 of the cart model (configs/edge_v3_stage8.toml): stage 7 (runs/edge-v3g, made by
# scripts/train_stage7.sh when it is missing) continued on its newer sets plus a sixth procedural
# library (seed 6) drawn with configs/appearance/edge.toml, which pushes leaf hue, value, the
# turf-like share and cast shadows towards the hard preset's edges. Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage7.sh  # its data, and stage 7 itself unless DATA_ONLY=1 (kept when finished)
[ -f data/lib-train6/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train6 --templates 60 --backgrounds 16 --seed 6
[ -f data/ds-v8-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train6 --out data/ds-v8-train -n 1200 \
    --seed 8 --background-pool 8 --appearance configs/appearance/edge.toml --density 3,24
# A third hard validation field, from a second validation library (seed 7) used nowhere else, denser (10 per
# m²) like the hard2 test field whose false sprays the other validation fields did not show.
[ -f data/lib-val2/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-val2 --templates 24 --backgrounds 8 --seed 7
[ -f data/field-val-hard4/field.json ] || $BIN/nutsedge synth field --out data/field-val-hard4 --width-m 0.6 --length-m 16 --density 10 \
    --lighting 0.3 --library data/lib-val2 --seed 4262 --appearance hard
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v3_stage8.toml runs/edge-v3h
