#!/usr/bin/env bash
# Every set and field that chooses or measures a cart model (edge/models/MODEL_CARD.md), none of the
# training sets: the validation sets (data/ds-v2-val, data/ds-val-hard) and the seven validation
# fields that choose thresholds and rules; the test sets (data/ds-test-own, data/ds-hard) and the
# test fields (data/field-own, data/field-hard, data/field-hard2, beside the bundled demo field)
# that measure them. The same commands, libraries and seeds as the training scripts that first made
# them (scripts/train_edge_v2.sh, train_stage7.sh, train_stage8.sh, train_stage9.sh), so a new
# machine can evaluate the shipped model without training anything. Each is made only when missing.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
mkdir -p data
lib() {  # lib NAME TEMPLATES BACKGROUNDS SEED
  [ -f "data/$1/manifest.json" ] || $BIN/nutsedge materials procedural --out "data/$1" --templates "$2" --backgrounds "$3" --seed "$4"
}
lib lib-train 60 16 0
lib lib-train2 60 16 1
lib lib-test 20 6 99
lib lib-hard 24 8 777
lib lib-val 24 8 5
lib lib-val2 24 8 7
lib lib-val3 24 8 11
lib lib-val4 24 8 12
# Validation sets (score thresholds).
[ -f data/ds-v2-val/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train --out data/ds-v2-val -n 60 \
    --seed 5000 --background-pool 3 --appearance randomised --density 3,20
[ -f data/ds-val-hard/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-train2 --out data/ds-val-hard -n 60 \
    --seed 5100 --background-pool 3 --appearance hard --density 10,24
# Test sets.
[ -f data/ds-test-own/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-test --out data/ds-test-own -n 100 \
    --seed 2000 --background-pool 4
[ -f data/ds-hard/coco_sp.json ] || $BIN/nutsedge synth images --library data/lib-hard --out data/ds-hard -n 100 \
    --seed 3000 --background-pool 4 --appearance hard --density 10,24
# Test fields (the demo field is bundled: edge/assets).
[ -f data/field-own/field.json ] || $BIN/nutsedge synth field --out data/field-own --width-m 0.6 --length-m 16 --density 8 --seed 4244
[ -f data/field-hard/field.json ] || $BIN/nutsedge synth field --out data/field-hard --width-m 0.6 --length-m 12 --density 6 \
    --lighting 0.3 --library data/lib-hard --seed 4242 --appearance hard
[ -f data/field-hard2/field.json ] || $BIN/nutsedge synth field --out data/field-hard2 --width-m 0.6 --length-m 12 --density 10 \
    --lighting 0.3 --library data/lib-hard --seed 4243 --appearance hard
# Validation fields (send and centre rules).
[ -f data/field-val-own/field.json ] || $BIN/nutsedge synth field --out data/field-val-own --width-m 0.6 --length-m 8 --density 8 --seed 4251
[ -f data/field-val-hard/field.json ] || $BIN/nutsedge synth field --out data/field-val-hard --width-m 0.6 --length-m 12 --density 8 \
    --lighting 0.3 --library data/lib-train2 --seed 4250 --appearance hard
for f_seed in field-val-hard2:4260 field-val-hard3:4261; do
  f=data/${f_seed%%:*}
  [ -f $f/field.json ] || $BIN/nutsedge synth field --out $f --width-m 0.6 --length-m 16 --density 8 --lighting 0.3 \
      --library data/lib-val --seed ${f_seed##*:} --appearance hard
done
[ -f data/field-val-hard4/field.json ] || $BIN/nutsedge synth field --out data/field-val-hard4 --width-m 0.6 --length-m 16 --density 10 \
    --lighting 0.3 --library data/lib-val2 --seed 4262 --appearance hard
for k in 3 4; do
  [ -f data/field-val-hard$((k + 2))/field.json ] || $BIN/nutsedge synth field --out data/field-val-hard$((k + 2)) --length-m 16 \
      --density 10 --lighting 0.3 --library data/lib-val$k --seed $((4262 + k)) --appearance hard
done
