#!/usr/bin/env bash
# Stage 7 of the cart model (configs/edge_v3_stage7.toml), the shipped v4: stage 6 (runs/edge-v3f,
# made by scripts/train_stage6.sh from v3 taken from git when it is missing) trained twice as long
# again at a lower rate, on its two sets plus a fifth procedural library (seed 4) drawn with the
# wide ranges and the first library (seed 0) with the randomised ones. Also makes what chose v4's
# settings (edge/models/MODEL_CARD.md), never trained on: the two validation sets (data/ds-val-hard:
# the second training library, the `hard` preset, a seed no other set uses; data/ds-v2-val) for the
# exported score threshold, and two hard validation fields from a library used nowhere else
# (data/lib-val) for targets.min_confidence. Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
scripts/train_stage6.sh
[ -f data/lib-train5/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train5 --templates 60 --backgrounds 16 --seed 4
[ -f data/lib-train/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train --templates 60 --backgrounds 16 --seed 0
[ -f data/ds-v7-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train5 --out data/ds-v7-train -n 1000 \
    --seed 7 --background-pool 8 --appearance configs/appearance/wide.toml --density 3,22
[ -f data/ds-v7r-train/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train --out data/ds-v7r-train -n 600 \
    --seed 9 --background-pool 8 --appearance randomised --density 3,20
[ -f data/ds-val-hard/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train2 --out data/ds-val-hard -n 60 \
    --seed 5100 --background-pool 3 --appearance hard --density 10,24
[ -f data/ds-v2-val/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train --out data/ds-v2-val -n 60 \
    --seed 5000 --background-pool 3 --appearance randomised --density 3,20
[ -f data/lib-val/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-val --templates 24 --backgrounds 8 --seed 5
for f_seed in field-val-hard2:4260 field-val-hard3:4261; do
  f=data/${f_seed%%:*}
  [ -f $f/field.json ] || $BIN/nutsedge synth field --out $f --width-m 0.6 --length-m 16 --density 8 --lighting 0.3 \
      --library data/lib-val --seed ${f_seed##*:} --appearance hard
done
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh
train configs/edge_v3_stage7.toml runs/edge-v3g
