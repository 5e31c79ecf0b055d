#!/usr/bin/env bash
# Rebuild the real-photo model (edge/models/carrot_weed.onnx) from the 39 carrot/weed photos in
# ../shared/data/carrot-weed (Lameski et al., ICT Innovations 2017; non-commercial use only):
#   photos -> COCO (class 2 = weed) -> split by photo (12 held out, stratified by lighting)
#   -> D_r (boxes of the 27 library photos) and a material library from the same 27 photos
#   -> 500 synthetic 1200x900 images -> two-stage KL Mask R-CNN on the cart model's
#      EfficientNet-Lite0-FPN (strides 16/32) body, started from the shipped nutsedge model's weights
#   -> ONNX (fp16 weights) with parity check, threshold chosen on the library photos (v3, v4: on 6
#      validation photos held out of the library)
#   -> evaluation on the 12 held-out photos beside the colour baseline.
# The default config (CONFIG=lite0_s16_v4, the shipped v4: v3 trained longer), CONFIG=lite0_s16_v3
# (v3: 512x384, 21 library photos, 6 for the threshold) and CONFIG=lite0_s16_v2init (v2: 576x432,
# all 27 library photos) start from runs/edge-v2b/model_final.pt: run scripts/train_edge_v2.sh first (about 2 h here).
# CONFIG=lite0_s16 starts from ImageNet alone.
# BASELINES=1 also trains the comparison runs of CARROT_WEED_CARD.md (lite0_s16 beside
# mbv3_scratch, one core each, then the no-D_r ablation lite0_synth_only).
# SHIP=0 evaluates without overwriting edge/models/carrot_weed.onnx.
# Data go to data/cw (v3, v4: data/cw-val) and runs to runs/ (both ignored by git). Re-running resumes
# every step.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
SRC=${SRC:-../shared/data/carrot-weed}
CONFIG=${CONFIG:-lite0_s16_v4}
# v3 and v4 hold 6 of the 27 library photos out as a validation part (data/cw-val): the shipped
# threshold is chosen on them. Earlier configs use data/cw and choose it on the library photos.
case "$CONFIG" in
  *_v3|*_v4) D=data/cw-val; VAL=6; NEEDS_V2=1 ;;
  *v2init) D=data/cw;     VAL=0; NEEDS_V2=1 ;;
  *)       D=data/cw;     VAL=0; NEEDS_V2=0 ;;
esac
if [ "$VAL" -gt 0 ]; then THRESHOLD_SET=$D/val.json; THRESHOLD_ON="the $VAL validation photos (best F1)"
else THRESHOLD_SET=$D/train.json; THRESHOLD_ON="the library photos (best F1)"; fi
if [ "$NEEDS_V2" = 1 ] && [ ! -f runs/edge-v2b/model_final.pt ]; then
  echo "train_carrot_weed.sh: $CONFIG starts from runs/edge-v2b/model_final.pt; run scripts/train_edge_v2.sh first (or CONFIG=lite0_s16)" >&2
  exit 2
fi
export OMP_WAIT_POLICY=PASSIVE
mkdir -p "$D" runs
[ -f $D/all.json ] || $BIN/nutsedge data import-masks --images $SRC/images --masks $SRC/masks --class 2 --label weed --out $D/all.json
[ -f $D/split.json ] || $BIN/nutsedge data split $D/all.json --test 12 --val $VAL --seed 0 --out $D
[ -f $D/dr.json ] || $BIN/nutsedge data import-masks --images $SRC/images --masks $SRC/masks --class 2 --label weed \
  --level box --split $D/split.json --part train --out $D/dr.json
[ -f $D/lib/manifest.json ] || $BIN/nutsedge materials import-masks --images $SRC/images --masks $SRC/masks --class 2 \
  --background-class 0,1 --patch-px 192 --patches-per-image 3 --split $D/split.json --part train --out $D/lib
[ -f $D/synth/coco_sb.json ] || $BIN/nutsedge synth images --library $D/lib --out $D/synth -n 500 --seed 0 --size 1200x900 --density 2,5

train() {  # train CONFIG_NAME (resumes when the run has a checkpoint)
  local run=runs/cw-$1
  if ls "$run"/checkpoints/step_*.pt >/dev/null 2>&1; then
    $BIN/nutsedge train --resume "$run"
  else
    $BIN/nutsedge train --config configs/carrot_weed/$1.toml --run-dir "$run"
  fi
}
if [ "${BASELINES:-0}" = 1 ]; then
  if [ "$D" != data/cw ]; then
    echo "train_carrot_weed.sh: the baselines train on data/cw; run BASELINES=1 with an earlier CONFIG" >&2
    exit 2
  fi
  # Side by side, one core each: the same CPU budget (as the model card measured them).
  train lite0_s16 & train mbv3_scratch & wait
  train lite0_synth_only
fi
train "$CONFIG"

# The shipped threshold: the best F1 on the validation photos (v3, v4) or the library photos (never
# on the test photos).
$BIN/nutsedge export runs/cw-$CONFIG --out runs/models/cw_$CONFIG.onnx
T=$($BIN/python scripts/score_sweep.py runs/models/cw_$CONFIG.onnx $THRESHOLD_SET | tail -n 1 | awk '{print $NF}')
$BIN/nutsedge export runs/cw-$CONFIG --out runs/models/cw_${CONFIG}_t.onnx --score-threshold "$T"
$BIN/nutsedge eval runs/models/cw_${CONFIG}_t.onnx --data $D/test.json --out runs/eval-cw-$CONFIG.json
$BIN/python - "$T" "$CONFIG" "$THRESHOLD_ON" <<'PY'
import json, sys
t = json.load(open(f"runs/eval-cw-{sys.argv[2]}.json"))["table"]
card = {"test_set": "carrot-weed, 12 held-out photos (split seed 0); derived skeletons and centres",
        "score_threshold": float(sys.argv[1]), "threshold_chosen_on": sys.argv[3],
        "precision": t["detection"]["precision"], "recall": t["detection"]["recall"],
        "mask_iou": t["mask_iou"]["mean"], **{k: t[k] for k in ("r_iou_mean", "c_s_mean", "r_a", "r_fn", "r_fp")}}
json.dump(card, open(f"runs/eval-cw-{sys.argv[2]}-card.json", "w"), indent=1)
PY
# fp16 weights where they hold parity (the shipped v2 does; v1 and the ImageNet-only lite0_s16 did
# not, CARROT_WEED_CARD.md), else fp32: export exits 1 when parity fails.
ship() { $BIN/nutsedge export runs/cw-$CONFIG --out edge/models/carrot_weed.onnx --score-threshold "$T" --eval-json runs/eval-cw-$CONFIG-card.json "$@"; }
if [ "${SHIP:-1}" = 1 ]; then
  ship --fp16-weights || { echo "train_carrot_weed.sh: fp16 weights fail the parity check; shipping fp32" >&2; ship; }
fi
$BIN/nutsedge eval baseline:exg-otsu --data $D/test.json --out runs/eval-cw-exg.json
