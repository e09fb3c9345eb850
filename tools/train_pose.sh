#!/usr/bin/env bash
# `make train-pose`: leave-one-subject-out CrossInfoMobileNet training on a synthetic
# MSRA-format dataset (generated when missing), then the report. Resumable: rerun after an
# interruption and finished folds are skipped, the interrupted one resumes.
#
# Sizing (environment variables, defaults = the committed example in docs/examples/pose-report):
#   SUBJECTS=3 GESTURES=6 FRAMES=40 SEED=0      synthetic data (frames per gesture)
#   MODEL=crossinfomobilenet-640 EPOCHS=8 BATCH=32 THREADS=1 WORKERS=1 DEVICE=auto
#   FOLD_DEVICES=  e.g. cuda:0,cuda:1 to run folds concurrently, one per GPU
#   DATA=data/msra-synth SHARDS=data/msra-synth-shards RUN=runs/pose-loo
# For real MSRA15: DATA=/path/to/cvpr15_MSRAHandGestureDB (P0..P8) runs the same pipeline.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
SUBJECTS=${SUBJECTS:-3}; GESTURES=${GESTURES:-6}; FRAMES=${FRAMES:-40}; SEED=${SEED:-0}
MODEL=${MODEL:-crossinfomobilenet-640}; EPOCHS=${EPOCHS:-8}; BATCH=${BATCH:-32}
THREADS=${THREADS:-1}; WORKERS=${WORKERS:-1}; DEVICE=${DEVICE:-auto}; FOLD_DEVICES=${FOLD_DEVICES:-}
DATA=${DATA:-data/msra-synth}; SHARDS=${SHARDS:-data/msra-synth-shards}; RUN=${RUN:-runs/pose-loo}

if [ ! -d "$DATA/P0" ]; then
  $PY -m hpe_train.cli synth-msra "$DATA" --subjects "$SUBJECTS" --gestures "$GESTURES" --frames "$FRAMES" --seed "$SEED"
fi
if [ ! -f "$SHARDS/manifest.json" ]; then
  $PY -m hpe_train.cli import-msra "$DATA" -o "$SHARDS"
fi
extra=()
if [ -n "$FOLD_DEVICES" ]; then extra+=(--fold-devices "$FOLD_DEVICES"); fi
$PY -m hpe_train.cli pose loo --data "$SHARDS" --out "$RUN" --model "$MODEL" --epochs "$EPOCHS" \
  --batch-size "$BATCH" --threads "$THREADS" --workers "$WORKERS" --device "$DEVICE" "${extra[@]}"
echo "report: $RUN/report/report.md"
