#!/usr/bin/env bash
# `make train-pose`: leave-one-subject-out CrossInfoMobileNet training on a synthetic
# MSRA-format dataset (generated when missing), then the report. Resumable: rerun after an
# interruption and finished folds are skipped, the interrupted one resumes.
#
# Sizing (environment variables, defaults = the committed example in docs/examples/pose-report):
#   SUBJECTS=3 GESTURES=6 FRAMES=200 SEED=0     synthetic data (frames per gesture)
#   MODEL=crossinfomobilenet-640 EPOCHS=16 BATCH=16 MAX_TRAIN_FRAMES=1200 (0 = all)
#   THREADS=1 WORKERS=0 DEVICE=auto
#   FOLD_DEVICES=  e.g. cuda:0,cuda:1 (or cpu,cpu) to run folds concurrently, one per device
#   DATA=datasets/msra-synth SHARDS=datasets/msra-synth-shards RUN=runs/pose-loo
# The CPU example used batch 16 and 1200 frames per epoch so that 16 epochs fit in minutes;
# on GPUs use the thesis' BATCH=128 MAX_TRAIN_FRAMES=0 and EPOCHS=130.
# For real MSRA15: DATA=/path/to/cvpr15_MSRAHandGestureDB (P0..P8) runs the same pipeline.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
SUBJECTS=${SUBJECTS:-3}; GESTURES=${GESTURES:-6}; FRAMES=${FRAMES:-200}; SEED=${SEED:-0}
MODEL=${MODEL:-crossinfomobilenet-640}; EPOCHS=${EPOCHS:-16}; BATCH=${BATCH:-16}
MAX_TRAIN_FRAMES=${MAX_TRAIN_FRAMES:-1200}
THREADS=${THREADS:-1}; WORKERS=${WORKERS:-0}; DEVICE=${DEVICE:-auto}; FOLD_DEVICES=${FOLD_DEVICES:-}
DATA=${DATA:-datasets/msra-synth}; SHARDS=${SHARDS:-datasets/msra-synth-shards}; RUN=${RUN:-runs/pose-loo}

if [ ! -d "$DATA/P0" ]; then
  $PY -m hpe_train.cli synth-msra "$DATA" --subjects "$SUBJECTS" --gestures "$GESTURES" --frames "$FRAMES" --seed "$SEED"
fi
if [ ! -f "$SHARDS/manifest.json" ]; then
  $PY -m hpe_train.cli import-msra "$DATA" -o "$SHARDS"
fi
extra=()
if [ -n "$FOLD_DEVICES" ]; then extra+=(--fold-devices "$FOLD_DEVICES"); fi
$PY -m hpe_train.cli pose loo --data "$SHARDS" --out "$RUN" --model "$MODEL" --epochs "$EPOCHS" \
  --batch-size "$BATCH" --max-train-frames "$MAX_TRAIN_FRAMES" --threads "$THREADS" --workers "$WORKERS" --device "$DEVICE" "${extra[@]}"
echo "report: $RUN/report/report.md"
