#!/usr/bin/env bash
# Reproduce the v2 edge model (issue 16) from nothing: procedural libraries (train, own test,
# hard test: three seeds, none shared) -> synthetic sets (training with appearance randomisation,
# an own test set with a new seed, a hard test set past the training ranges) -> KL Mask R-CNN
# from the ImageNet EfficientNet-Lite0 body (configs/edge_v2.toml, resumable) -> ONNX export.
# Data go to data/, runs to runs/ (both ignored by git). Re-running resumes every step.
# STAGES=2 (default) trains the shipped two stages; STAGES=3, 4 or 5 continues with the later stages
# (configs/edge_v2_stage{3,4,5}.toml; 4 also makes a second data set, 5 a third with the wider
# appearance ranges of configs/appearance/wide.toml).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
mkdir -p data
[ -f data/lib-train/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train --templates 60 --backgrounds 16 --seed 0
[ -f data/lib-test/manifest.json ]  || $BIN/nutsedge materials procedural --out data/lib-test --templates 20 --backgrounds 6 --seed 99
[ -f data/lib-hard/manifest.json ]  || $BIN/nutsedge materials procedural --out data/lib-hard --templates 24 --backgrounds 8 --seed 777
STAGES=${STAGES:-2}
# A second training library and set (stage 4, configs/edge_v2_stage4.toml): new plants and turf.
if [ "$STAGES" -ge 4 ]; then
  [ -f data/lib-train2/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train2 --templates 60 --backgrounds 16 --seed 1
  $BIN/nutsedge synth images --library data/lib-train2 --out data/ds-v3-train -n 1200 --seed 1 --background-pool 8 \
      --appearance randomised --density 3,20
fi
# A third library and set (stage 5, configs/edge_v2_stage5.toml): wider appearance ranges.
if [ "$STAGES" -ge 5 ]; then
  [ -f data/lib-train3/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train3 --templates 60 --backgrounds 16 --seed 2
  $BIN/nutsedge synth images --library data/lib-train3 --out data/ds-v4-train -n 1000 --seed 2 --background-pool 8 \
      --appearance configs/appearance/wide.toml --density 3,22
fi
$BIN/nutsedge synth images --library data/lib-train --out data/ds-v2-train -n 1200 --seed 0 --background-pool 8 \
    --appearance randomised --density 3,20
$BIN/nutsedge synth images --library data/lib-train --out data/ds-v2-val -n 60 --seed 5000 --background-pool 3 \
    --appearance randomised --density 3,20   # chooses the score threshold, never trained on
$BIN/nutsedge synth images --library data/lib-test --out data/ds-test-own -n 100 --seed 2000 --background-pool 4
$BIN/nutsedge synth images --library data/lib-hard --out data/ds-hard -n 100 --seed 3000 --background-pool 4 \
    --appearance hard --density 10,24
[ -f data/field-hard/field.json ] || $BIN/nutsedge synth field --out data/field-hard --width-m 0.6 --length-m 12 --density 6 \
    --lighting 0.3 --library data/lib-hard --seed 4242 --appearance hard
[ -f data/field-hard2/field.json ] || $BIN/nutsedge synth field --out data/field-hard2 --width-m 0.6 --length-m 12 --density 10 \
    --lighting 0.3 --library data/lib-hard --seed 4243 --appearance hard
# A longer strip in the demo field's own style (procedural materials, no appearance preset), so
# that the demo-style closed-loop figures rest on ~100 plants with the demo field.
[ -f data/field-own/field.json ] || $BIN/nutsedge synth field --out data/field-own --width-m 0.6 --length-m 16 --density 8 --seed 4244
# Two validation fields for choosing send and centre rules (targets.min_confidence,
# model.centre_source; never in a table of the model card): the hard preset with the second
# training library (seed 1), and the demo's style.
[ -f data/lib-train2/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train2 --templates 60 --backgrounds 16 --seed 1
[ -f data/field-val-hard/field.json ] || $BIN/nutsedge synth field --out data/field-val-hard --width-m 0.6 --length-m 12 --density 8 \
    --lighting 0.3 --library data/lib-train2 --seed 4250 --appearance hard
[ -f data/field-val-own/field.json ] || $BIN/nutsedge synth field --out data/field-val-own --width-m 0.6 --length-m 8 --density 8 --seed 4251
[ "${DATA_ONLY:-0}" = 1 ] && exit 0
. scripts/_train_or_resume.sh  # train CONFIG RUN_DIR: start or resume
train configs/edge_v2.toml runs/edge-v2                 # stage 1: 600 steps from ImageNet
train configs/edge_v2_stage2.toml runs/edge-v2b         # stage 2: 640 more from runs/edge-v2/model_final.pt
# STAGES=3 / 4: the experiments that followed the shipped v2.1 (edge/models/MODEL_CARD.md).
if [ "$STAGES" -ge 3 ]; then train configs/edge_v2_stage3.toml runs/edge-v2c; fi  # 480 more, same data, lower rate
if [ "$STAGES" -ge 4 ]; then train configs/edge_v2_stage4.toml runs/edge-v2d; fi  # 480 more on ds-v2-train + ds-v3-train
if [ "$STAGES" -ge 5 ]; then train configs/edge_v2_stage5.toml runs/edge-v2e; fi  # 660 more, + ds-v4-train (wide)
# Export (up to 24 plants a frame; the mask head only for scores >= 0.3), the threshold with the
# best F1 on the validation set, then every figure of edge/models/MODEL_CARD.md:
#   RUN=runs/edge-v2b NAME=v2b scripts/eval_edge_v2.sh
