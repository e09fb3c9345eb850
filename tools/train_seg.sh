#!/usr/bin/env bash
# HandSeg variant study on synthetic data through the whole glovelabel chain (thesis §3.3-3.4,
# Table 1, Figures 5-7):
#   glovelabel synth (TRAIN_RECORDINGS + TEST_RECORDINGS recordings, distinct seeds) -> glovelabel
#   ingest (auto labels; glove rectangles from the ground truth of the best two-glove frame stand in for
#   the user's clicks) -> shards -> hpe-train seg train (each variant, on the auto labels = unreviewed
#   frames) -> seg eval on the held-out test recordings against the renderer's ground truth -> compare.
# Usage: bash tools/train_seg.sh 8 16 32 64        (make train-seg VARIANTS="8 16 32 64")
# Sizing (env): TRAIN_RECORDINGS=45 TEST_RECORDINGS=6 FRAMES=100 EPOCHS=60 SCENE=easy THREADS=2
#   TRAIN_ARGS (default "--lr 2e-3 --batch-size 16 --lr-schedule cosine --class-weights auto --crop 160x128
#   --ema 0.999": the recipe that converges within a CPU budget, docs/segmentation.md; TRAIN_ARGS="" trains
#   with the thesis's Adam 2e-4 / batch 32 on whole frames).
#   CHECKPOINT (default last: the weights at the end of the cosine schedule, averaged; best = best.pt by
#   validation F1 on the one held-out training recording, which is noisy at 100 frames).
#   EVAL_ARGS (default "": e.g. "--tta-flip"; every report has raw, largest-component and component-vote scores).
#   DATA=datasets/synth-seg RUNS=runs/seg DATA_ONLY=1 (stop after the shards).
# Everything already made is reused, so a rerun after a kill continues where it stopped.
# The body is one { ... } block so bash parses it whole: editing the file mid-run is harmless.
{
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
TRAIN_RECORDINGS=${TRAIN_RECORDINGS:-45}
TEST_RECORDINGS=${TEST_RECORDINGS:-6}
FRAMES=${FRAMES:-100}
EPOCHS=${EPOCHS:-60}
CHECKPOINT=${CHECKPOINT:-last}
SCENE=${SCENE:-easy}
THREADS=${THREADS:-2}
TRAIN_ARGS=${TRAIN_ARGS---lr 2e-3 --batch-size 16 --lr-schedule cosine --class-weights auto --crop 160x128 --ema 0.999}
EVAL_ARGS=${EVAL_ARGS:-}
DATA=${DATA:-datasets/synth-seg}
RUNS=${RUNS:-runs/seg}
VARIANTS=("$@")
[ ${#VARIANTS[@]} -gt 0 ] || VARIANTS=(8)
if [ "$CHECKPOINT" != last ] && [ "$CHECKPOINT" != best ]; then
  echo "error: CHECKPOINT must be last or best, got '$CHECKPOINT'" >&2; exit 2
fi
if [ "$TRAIN_RECORDINGS" -lt 2 ] || [ "$TEST_RECORDINGS" -lt 1 ]; then
  echo "error: need TRAIN_RECORDINGS >= 2 (one is held out for validation) and TEST_RECORDINGS >= 1" >&2; exit 2
fi
GL="$PY -m glovelabel.cli"
HT="$PY -m hpe_train.cli"
mkdir -p "$DATA/rec" "$DATA/train" "$DATA/test-auto" "$DATA/test"

# Training recordings synth-<scene>-NN use seeds 1000+NN, test recordings synth-<scene>-test-NN seeds
# 2000+NN: growing either set never moves a recording from one side to the other.
make_recording() {  # $1 = recording id, $2 = seed, $3 = train | test
  local rec=$1 seed=$2 side=$3 mkv="$DATA/rec/$1.mkv" dest
  if [ ! -f "$mkv" ]; then
    echo "== synth $rec ($FRAMES frames, seed $seed)"
    $GL synth "$mkv" --frames "$FRAMES" --seed "$seed" --scene "$SCENE" --quiet
  fi
  dest="$DATA/$side/$rec"; [ "$side" = test ] && dest="$DATA/test-auto/$rec"
  if ! ls "$dest"/*.h5 >/dev/null 2>&1; then
    read -r k left right < <($PY -m hpe_train.seg.synthdata rects "$DATA/rec/$rec.gt.h5")
    echo "== ingest $rec -> $side (seed frame $k: left $left, right $right)"
    $GL ingest "$mkv" -o "$dest" --recording-id "$rec" --subject synth \
      --left "$left" --right "$right" --seed-frames "$k" --refine depth --color-format none >/dev/null
  fi
  if [ "$side" = test ] && ! ls "$DATA/test/$rec"/*.h5 >/dev/null 2>&1; then
    $PY -m hpe_train.seg.synthdata gt-shards "$DATA/test-auto/$rec" "$DATA/rec/$rec.gt.h5" "$DATA/test/$rec"
  fi
}
for ((i = 0; i < TEST_RECORDINGS; i++)); do
  make_recording "$(printf "synth-%s-test-%02d" "$SCENE" "$i")" $((2000 + i)) test
done
for ((i = 0; i < TRAIN_RECORDINGS; i++)); do
  make_recording "$(printf "synth-%s-%02d" "$SCENE" "$i")" $((1000 + i)) train
done
[ "${DATA_ONLY:-0}" = 1 ] && { echo "shards ready in $DATA/{train,test}"; exit 0; }

runs=()
for c in "${VARIANTS[@]}"; do
  run="$RUNS/handseg-$c"
  runs+=("$run")
  if [ ! -f "$run/summary.json" ]; then
    resume=(); [ -f "$run/last.pt" ] && resume=(--resume)
    echo "== train handseg-$c ($EPOCHS epochs) -> $run"
    # Auto labels are unreviewed frames: --include-unreviewed. One training recording is held out
    # for validation / best.pt; the test recordings are never seen in training. The frames fit in
    # RAM (--cache), so later epochs skip HDF5 decoding and no worker processes are needed.
    $HT seg train --data "$DATA/train" --model "handseg-$c" --out "$run" --epochs "$EPOCHS" \
      --include-unreviewed --val-fraction "$(awk "BEGIN{print 1/$TRAIN_RECORDINGS}")" --workers 0 --cache \
      --threads "$THREADS" "${resume[@]}" $TRAIN_ARGS
  fi
  echo "== eval handseg-$c on held-out recordings (ground-truth labels)"
  $HT seg eval --checkpoint "$run/$CHECKPOINT.pt" --data "$DATA/test" --out "$run/eval" --force --quiet $EVAL_ARGS
  $HT seg report "$run" --force >/dev/null
done
$HT seg compare "${runs[@]}" --out "$RUNS/compare" --force
exit
}
