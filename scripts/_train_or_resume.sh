# Sourced by the training scripts (needs $BIN). train CONFIG RUN_DIR: start the run, or resume it
# from its newest checkpoint; a finished run (model_final.pt) is kept as it is.
# fresh_set LIB DS SEED N DENSITY [APPEARANCE]: a procedural library data/LIB (60 templates, 24
# backgrounds) and a synthetic set data/DS of N images from it with the cart's appearance ranges
# (APPEARANCE, default configs/appearance/edge.toml), both seeded with SEED; each made only when
# missing.
train() {
  if [ -f "$2/model_final.pt" ]; then return 0; fi
  if ls "$2"/checkpoints/step_*.pt >/dev/null 2>&1; then
    $BIN/nutsedge train --resume "$2"
  else
    $BIN/nutsedge train --config "$1" --run-dir "$2"
  fi
}

fresh_set() {
  [ -f "data/$1/manifest.json" ] || $BIN/nutsedge materials procedural --out "data/$1" --templates 60 --backgrounds 24 --seed "$3"
  [ -f "data/$2/coco_sp.json" ] || $BIN/nutsedge synth images --library "data/$1" --out "data/$2" -n "$4" \
      --seed "$3" --background-pool 8 --appearance "${6:-configs/appearance/edge.toml}" --density "$5"
}

# v9_from_git: v9 as shipped (commit f4acb1d) at runs/models/v9_shipped.onnx, where stages 17 and
# up start from (their [init] weights_path); taken from git only when missing.
v9_from_git() {
  mkdir -p data runs/models
  [ -f runs/models/v9_shipped.onnx ] || git show f4acb1d:edge/models/nutsedge_edge.onnx > runs/models/v9_shipped.onnx
}
