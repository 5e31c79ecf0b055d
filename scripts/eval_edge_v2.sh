#!/usr/bin/env bash
# The figures of the v2 model card, beside the model it replaces and the green-threshold baseline:
# export the v2 run, choose its score threshold on data/ds-v2-val (best F1), evaluate on the own
# test set (new seed, other library) and the hard test set, then the lockstep centre benchmark on
# the demo field, a 16 m strip in its style and the two hard fields at 1 and 2 m/s. Outputs under runs/evals/ and
# benchmarks/results/. MODEL=... evaluates another file instead of exporting; RUN=runs/edge-v2b
# NAME=v2b evaluates the second stage (configs/edge_v2_stage2.toml) under its own names;
# NEW_ONLY=1 skips the old model and the green threshold (their figures do not change); DETS=...
# picks the centre benchmark's detectors (e.g. DETS=model,model-head,model-decoder for a centre-head model).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
RUN=${RUN:-runs/edge-v2}
NAME=${NAME:-v2}
NEW_ONLY=${NEW_ONLY:-0}
OLD=${OLD:-edge/models/nutsedge_edge.onnx}
mkdir -p runs/evals runs/models
if [ -z "${MODEL:-}" ]; then
  MODEL=runs/models/$NAME.onnx
  $BIN/nutsedge export "$RUN" --out "runs/models/${NAME}_raw.onnx" --detections-per-img 24 --box-score-thresh 0.3
  $BIN/python scripts/score_sweep.py "runs/models/${NAME}_raw.onnx" data/ds-v2-val/annotations.json \
    | tee "runs/evals/$NAME-val-sweep.txt"
  THR=$(tail -1 "runs/evals/$NAME-val-sweep.txt" | awk '{print $NF}')
  echo "score threshold (best F1 on data/ds-v2-val): $THR"
  $BIN/nutsedge export "$RUN" --out "$MODEL" --detections-per-img 24 --box-score-thresh 0.3 --score-threshold "$THR"
fi
for d in ds-test-own ds-hard; do
  models=("$MODEL"); [ "$NEW_ONLY" = 1 ] || models+=("$OLD" baseline:green)
  for m in "${models[@]}"; do
    n=$(basename "$m" .onnx | tr ':' '_')
    $BIN/nutsedge eval "$m" --data "data/$d/annotations.json" --threads 2 --no-progress --out "runs/evals/$n-$d.json" \
      > "runs/evals/$n-$d.txt"
  done
done
for f in edge/assets/demo_field/field.json data/field-own/field.json data/field-hard/field.json data/field-hard2/field.json; do
  n=$(basename "$(dirname "$f")")
  dets=model,oracle,green; [ "$NEW_ONLY" = 1 ] && dets=model
  dets=${DETS:-$dets}
  $BIN/python benchmarks/bench_centres.py --detectors "$dets" --speeds 1,2 --field "$f" \
    --model "$MODEL" --name "centres_${n}_$NAME"
  [ "$NEW_ONLY" = 1 ] || $BIN/python benchmarks/bench_centres.py --detectors model --speeds 1,2 --field "$f" \
    --model "$OLD" --name "centres_${n}_old"
done
