#!/usr/bin/env bash
# The figures of the v2 model card, beside the model it replaces and the green-threshold baseline:
# export the v2 run, choose its score threshold on data/ds-v2-val (best F1), evaluate on the own
# test set (new seed, other library) and the hard test set, then the lockstep centre benchmark on
# the demo field, a 16 m strip in its style and the two hard fields at 1 and 2 m/s. Outputs under runs/evals/ and
# benchmarks/results/. MODEL=... evaluates another file instead of exporting.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
RUN=${RUN:-runs/edge-v2}
OLD=${OLD:-edge/models/nutsedge_edge.onnx}
mkdir -p runs/evals runs/models
if [ -z "${MODEL:-}" ]; then
  MODEL=runs/models/v2.onnx
  $BIN/nutsedge export "$RUN" --out runs/models/v2_raw.onnx --detections-per-img 24 --box-score-thresh 0.3
  THR=$($BIN/python scripts/score_sweep.py runs/models/v2_raw.onnx data/ds-v2-val/annotations.json | tail -1 | awk '{print $NF}')
  echo "score threshold (best F1 on data/ds-v2-val): $THR"
  $BIN/nutsedge export "$RUN" --out "$MODEL" --detections-per-img 24 --box-score-thresh 0.3 --score-threshold "$THR"
fi
for d in ds-test-own ds-hard; do
  for m in "$MODEL" "$OLD" baseline:green; do
    n=$(basename "$m" .onnx | tr ':' '_')
    $BIN/nutsedge eval "$m" --data "data/$d/annotations.json" --threads 2 --no-progress --out "runs/evals/$n-$d.json" \
      > "runs/evals/$n-$d.txt"
  done
done
for f in edge/assets/demo_field/field.json data/field-own/field.json data/field-hard/field.json data/field-hard2/field.json; do
  n=$(basename "$(dirname "$f")")
  $BIN/python benchmarks/bench_centres.py --detectors model,oracle,green --speeds 1,2 --field "$f" \
    --model "$MODEL" --name "centres_${n}_v2"
  $BIN/python benchmarks/bench_centres.py --detectors model --speeds 1,2 --field "$f" --model "$OLD" \
    --name "centres_${n}_old"
done
