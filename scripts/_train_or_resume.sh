# Sourced by the training scripts (needs $BIN). train CONFIG RUN_DIR: start the run, or resume it
# from its newest checkpoint; a finished run (model_final.pt) is kept as it is.
train() {
  if [ -f "$2/model_final.pt" ]; then return 0; fi
  if ls "$2"/checkpoints/step_*.pt >/dev/null 2>&1; then
    $BIN/nutsedge train --resume "$2"
  else
    $BIN/nutsedge train --config "$1" --run-dir "$2"
  fi
}
