#!/usr/bin/env bash
# HandSeg variant study on synthetic data through the whole glovelabel chain (thesis §3.3-3.4,
# Table 1, Figures 5-7):
#   glovelabel synth (RECORDINGS recordings, distinct seeds) -> glovelabel ingest (auto labels, glove
#   rectangles from frame-k ground truth standing in for the user's clicks) -> shards ->
#   hpe-train seg train (each variant, auto labels = unreviewed frames) -> seg eval on the
#   TEST_RECORDINGS held-out recordings against the renderer's ground truth -> seg compare.
# Usage: bash tools/train_seg.sh 8 16 32 64        (make train-seg VARIANTS="8 16 32 64")
# Sizing (env): RECORDINGS=8 TEST_RECORDINGS=2 FRAMES=100 EPOCHS=20 SCENE=easy THREADS=2
#   DATA=datasets/synth-seg RUNS=runs/seg DATA_ONLY=1 (stop after the shards) TRAIN_ARGS="..." (extra).
# Everything already made is reused, so a rerun after a kill continues where it stopped.
# The body is one { ... } block so bash parses it whole: editing the file mid-run is harmless.
{
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
RECORDINGS=${RECORDINGS:-8}
TEST_RECORDINGS=${TEST_RECORDINGS:-2}
FRAMES=${FRAMES:-100}
EPOCHS=${EPOCHS:-20}
SCENE=${SCENE:-easy}
THREADS=${THREADS:-2}
DATA=${DATA:-datasets/synth-seg}
RUNS=${RUNS:-runs/seg}
VARIANTS=("$@")
[ ${#VARIANTS[@]} -gt 0 ] || VARIANTS=(8)
if [ "$TEST_RECORDINGS" -ge "$RECORDINGS" ]; then
  echo "error: TEST_RECORDINGS ($TEST_RECORDINGS) must be smaller than RECORDINGS ($RECORDINGS)" >&2; exit 2
fi
GL="$PY -m glovelabel.cli"
HT="$PY -m hpe_train.cli"
mkdir -p "$DATA/rec" "$DATA/train" "$DATA/test-auto" "$DATA/test"

n_train=$((RECORDINGS - TEST_RECORDINGS))
for ((i = 0; i < RECORDINGS; i++)); do
  rec=$(printf "synth-%s-%02d" "$SCENE" "$i")
  mkv="$DATA/rec/$rec.mkv"
  if [ ! -f "$mkv" ]; then
    echo "== synth $rec ($FRAMES frames, seed $((1000 + i)))"
    $GL synth "$mkv" --frames "$FRAMES" --seed $((1000 + i)) --scene "$SCENE" --quiet
  fi
  if [ "$i" -lt "$n_train" ]; then side=train; else side=test-auto; fi
  if ! ls "$DATA/$side/$rec"/*.h5 >/dev/null 2>&1; then
    read -r k left right < <($PY -m hpe_train.seg.synthdata rects "$DATA/rec/$rec.gt.h5")
    echo "== ingest $rec -> $side (seed frame $k: left $left, right $right)"
    $GL ingest "$mkv" -o "$DATA/$side/$rec" --recording-id "$rec" --subject synth \
      --left "$left" --right "$right" --seed-frames "$k" --refine depth --color-format none >/dev/null
  fi
  if [ "$side" = test-auto ] && ! ls "$DATA/test/$rec"/*.h5 >/dev/null 2>&1; then
    $PY -m hpe_train.seg.synthdata gt-shards "$DATA/test-auto/$rec" "$DATA/rec/$rec.gt.h5" "$DATA/test/$rec"
  fi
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
      --include-unreviewed --val-fraction "$(awk "BEGIN{print 1/$n_train}")" --workers 0 --cache \
      --threads "$THREADS" "${resume[@]}" ${TRAIN_ARGS:-}
  fi
  echo "== eval handseg-$c on held-out recordings (ground-truth labels)"
  $HT seg eval --checkpoint "$run/best.pt" --data "$DATA/test" --out "$run/eval" --force --quiet
  $HT seg report "$run" --force >/dev/null
done
$HT seg compare "${runs[@]}" --out "$RUNS/compare" --force
exit
}
