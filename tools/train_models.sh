#!/usr/bin/env bash
# `make models`: train the default HandSeg and pose models that ship in models/ (CPU, resumable).
#
#   seg:  hpe_train.seg.synthdata render-shards (synthetic scenes rendered straight to 320x240
#         shards with the renderer's ground truth, every recording with its own random sensor:
#         structured light or time of flight, noise, holes, flying pixels) -> hpe-train seg train
#         handseg-8 (the docs/segmentation.md CPU recipe: 160x128 windows, cosine, EMA) -> seg eval
#         on held-out recordings (other seeds) against the ground truth
#   pose: hpe_train.synth_msra --views wide (right hands, palm and back towards the camera) ->
#         import-msra, plus hpe_train.pose.scenedata (every hand of rendered recordings, left ones
#         mirrored) -> hpe-train pose train $POSE_MODEL (crossinfomobilenet-128) on both, one subject of each
#         held out
#   then: hpe_train.infer.weights ship: fp16 (seg) or int8 (pose) weights + models/<name>.json cards (sha256)
#
# Sizing (env): SEG_TRAIN_RECORDINGS=24 SEG_TEST_RECORDINGS=4 SEG_FRAMES=60 SEG_EPOCHS=75
#   POSE_SUBJECTS=8 POSE_GESTURES=17 POSE_FRAMES=20 POSE_SCENES=20 POSE_SCENE_FRAMES=60
#   POSE_EPOCHS=10 POSE_MAX_TRAIN_FRAMES=2500
#   THREADS=1 (per training process) DATA=datasets/models RUNS=runs/models OUT=models
#   ONLY=seg|pose (one chain only; default both, one after the other unless PARALLEL=1)
# Everything already made is reused: a rerun after a kill continues where it stopped.
# The body is one { ... } block so bash parses it whole: editing the file mid-run is harmless.
{
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
SEG_TRAIN_RECORDINGS=${SEG_TRAIN_RECORDINGS:-24}
SEG_TEST_RECORDINGS=${SEG_TEST_RECORDINGS:-4}
SEG_FRAMES=${SEG_FRAMES:-60}
SEG_EPOCHS=${SEG_EPOCHS:-75}
POSE_SUBJECTS=${POSE_SUBJECTS:-8}
POSE_GESTURES=${POSE_GESTURES:-17}
POSE_FRAMES=${POSE_FRAMES:-20}
POSE_EPOCHS=${POSE_EPOCHS:-10}
POSE_MODEL=${POSE_MODEL:-crossinfomobilenet-128}
POSE_SCENES=${POSE_SCENES:-20}
POSE_SCENE_FRAMES=${POSE_SCENE_FRAMES:-60}
POSE_MAX_TRAIN_FRAMES=${POSE_MAX_TRAIN_FRAMES:-2500}
THREADS=${THREADS:-1}
DATA=${DATA:-datasets/models}
RUNS=${RUNS:-runs/models}
OUT=${OUT:-models}
ONLY=${ONLY:-}
HT="$PY -m hpe_train.cli"
mkdir -p "$DATA" "$RUNS" "$OUT"

seg_chain() {
  local t0 run="$RUNS/handseg-8"
  t0=$(date +%s)
  echo "== seg data: $SEG_TRAIN_RECORDINGS train + $SEG_TEST_RECORDINGS test recordings x $SEG_FRAMES frames"
  # Train seeds 3000+k, test seeds 4000+k: never the same scene on both sides.
  $PY -m hpe_train.seg.synthdata render-shards "$DATA/seg-train" --recordings "$SEG_TRAIN_RECORDINGS" \
    --frames "$SEG_FRAMES" --seed 3000 --prefix synth-mix --quiet
  $PY -m hpe_train.seg.synthdata render-shards "$DATA/seg-test" --recordings "$SEG_TEST_RECORDINGS" \
    --frames "$SEG_FRAMES" --seed 4000 --prefix synth-mix-test --quiet
  if [ ! -f "$run/summary.json" ]; then
    local resume=(); [ -f "$run/last.pt" ] && resume=(--resume)
    echo "== seg train handseg-8 ($SEG_EPOCHS epochs) -> $run"
    $HT seg train --data "$DATA/seg-train" --model handseg-8 --out "$run" --epochs "$SEG_EPOCHS" \
      --val-fraction "$(awk "BEGIN{print 1/$SEG_TRAIN_RECORDINGS}")" --workers 0 --cache --threads "$THREADS" \
      --lr 2e-3 --batch-size 16 --lr-schedule cosine --class-weights auto --crop 160x128 --ema 0.999 \
      "${resume[@]}"
  fi
  echo "== seg eval on the held-out recordings (renderer ground truth)"
  $HT seg eval --checkpoint "$run/last.pt" --data "$DATA/seg-test" --out "$run/eval" --force --quiet
  echo "$(( $(date +%s) - t0 ))" > "$run/chain_wall_s.txt"
}

pose_chain() {
  local t0 run="$RUNS/pose" test_subject="P$((POSE_SUBJECTS - 1))"
  t0=$(date +%s)
  if [ ! -f "$DATA/pose-msra/synth_msra.json" ]; then
    echo "== pose data: $POSE_SUBJECTS subjects x $POSE_GESTURES gestures x $POSE_FRAMES frames, wide views"
    $PY -m hpe_train.synth_msra "$DATA/pose-msra" --subjects "$POSE_SUBJECTS" --gestures "$POSE_GESTURES" \
      --frames "$POSE_FRAMES" --seed 11 --views wide
  fi
  if [ ! -f "$DATA/pose-shards/manifest.json" ]; then
    $HT import-msra "$DATA/pose-msra" -o "$DATA/pose-shards" --force --no-progress
  fi
  # hands cut out of rendered recordings (forearm, sleeve, body behind, a sensor's artefacts):
  # the lone MSRA-like hands alone left the network no better than the mean pose on them
  echo "== pose data: $POSE_SCENES scene recordings x $POSE_SCENE_FRAMES frames, every visible hand"
  $PY -m hpe_train.pose.scenedata "$DATA/pose-scenes" --recordings "$POSE_SCENES" --frames "$POSE_SCENE_FRAMES" \
    --seed 5000 --quiet
  $PY -m hpe_train.pose.scenedata mix "$DATA/pose-mix" "$DATA/pose-shards" "$DATA/pose-scenes"
  test_subject="$test_subject,S$((POSE_SCENES - 1))"
  if [ ! -f "$run/done.json" ]; then
    local resume=(); [ -f "$run/last.pt" ] && resume=(--resume)
    echo "== pose train $POSE_MODEL ($POSE_EPOCHS epochs, $test_subject held out) -> $run"
    $HT pose train --data "$DATA/pose-mix" --out "$run" --test-subjects "$test_subject" \
      --model "$POSE_MODEL" --epochs "$POSE_EPOCHS" --batch-size 16 \
      --max-train-frames "$POSE_MAX_TRAIN_FRAMES" --threads "$THREADS" --workers 0 --device cpu \
      --no-progress "${resume[@]}"
  fi
  echo "$(( $(date +%s) - t0 ))" > "$run/chain_wall_s.txt"
}

if [ -z "$ONLY" ] && [ "${PARALLEL:-0}" = 1 ]; then
  seg_chain > "$RUNS/seg.log" 2>&1 &
  seg_pid=$!
  pose_chain > "$RUNS/pose.log" 2>&1
  wait "$seg_pid"
else
  [ "$ONLY" = pose ] || seg_chain
  [ "$ONLY" = seg ] || pose_chain
fi

[ -f "$RUNS/handseg-8/eval/report.json" ] && \
  $PY -m hpe_train.infer.weights ship "$RUNS/handseg-8/last.pt" "$OUT/handseg-8.pt" --task seg \
    --run "$RUNS/handseg-8" --eval "$RUNS/handseg-8/eval/report.json"
[ -f "$RUNS/pose/done.json" ] && \
  $PY -m hpe_train.infer.weights ship "$RUNS/pose/last.pt" "$OUT/$POSE_MODEL.pt" --task pose --weights int8 \
    --run "$RUNS/pose" --eval "$RUNS/pose/eval.json"
$PY -m hpe_train.infer.weights cards "$OUT"
echo "models in $OUT/ (cards: $OUT/README.md, data in $OUT/*.json)"
exit
}
