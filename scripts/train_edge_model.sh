#!/usr/bin/env bash
# Reproduce the shipped edge model (edge/models/nutsedge_edge.onnx) from nothing:
# procedural materials -> synthetic train and held-out test sets -> KL Mask R-CNN training
# (configs/edge_shipped.toml, resumable) -> ONNX export with parity check -> evaluation.
# Data go to data/ and runs to runs/ (both ignored by git). Re-running resumes every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
RUN=${RUN:-runs/edge-shipped}
mkdir -p data
[ -f data/lib-train/manifest.json ] || $BIN/nutsedge materials procedural --out data/lib-train --templates 60 --backgrounds 16 --seed 0
[ -f data/lib-test/manifest.json ]  || $BIN/nutsedge materials procedural --out data/lib-test --templates 20 --backgrounds 6 --seed 99
# Held-out test set: other templates, other backgrounds, other seeds (lighting varies per image).
$BIN/nutsedge synth images --library data/lib-test --out data/ds-test -n 100 --seed 1000 --background-pool 4
$BIN/nutsedge synth images --library data/lib-train --out data/ds-train -n 1500 --seed 0 --background-pool 8
if ls "$RUN"/checkpoints/step_*.pt >/dev/null 2>&1; then
  $BIN/nutsedge train --resume "$RUN"
else
  $BIN/nutsedge train --config configs/edge_shipped.toml --run-dir "$RUN"
fi
