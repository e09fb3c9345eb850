#!/usr/bin/env bash
# `make demo`: the main job on the bundled sample, end to end on CPU in a few minutes:
#   bundled sample recording -> glovelabel ingest (automatic glove colours, §3.2 auto-labels)
#   -> glovelabel info -> a short HandSeg-8 training on the auto labels -> evaluation against
#   the renderer's ground truth -> report (Markdown + JSON + PNGs).
# The demo trains and evaluates on the same 2.5 s recording: it shows the pipeline working,
# not generalisation (`make train-seg` holds out whole recordings for that).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
OUT=${DEMO_OUT:-runs/demo}
EPOCHS=${DEMO_EPOCHS:-8}
GL="$PY -m glovelabel.cli"
HT="$PY -m hpe_train.cli"

echo "== 1/5 bundled sample (datasets/sample/, made by 'make sample' when missing)"
$PY tools/make_sample.py

echo "== 2/5 glovelabel ingest datasets/sample/sample.mov -> $OUT/shards"
$GL ingest datasets/sample/sample.mov -o "$OUT/shards" --recording-id sample --subject demo --force

echo "== 3/5 glovelabel info"
$GL validate "$OUT/shards"
$GL info "$OUT/shards"

echo "== 4/5 hpe-train seg train handseg-8 ($EPOCHS epochs on the auto labels)"
rm -rf "$OUT/handseg-8"
$HT seg train --data "$OUT/shards" --model handseg-8 --out "$OUT/handseg-8" --epochs "$EPOCHS" \
  --include-unreviewed --val-fraction 0 --workers 0 --cache \
  --lr 2e-3 --batch-size 16 --lr-schedule cosine --class-weights auto

echo "== 5/5 hpe-train seg eval against the ground-truth labels"
$PY -m hpe_train.seg.synthdata gt-shards "$OUT/shards" datasets/sample/sample.gt.h5 "$OUT/gt-shards" --force
$HT seg eval --checkpoint "$OUT/handseg-8/best.pt" --data "$OUT/gt-shards" --out "$OUT/report" --force --quiet
$HT seg report "$OUT/handseg-8" --force >/dev/null || true
echo
cat "$OUT/report/report.md" | head -40
echo
echo "demo done: shards in $OUT/shards, model in $OUT/handseg-8, report in $OUT/report/ (report.md, *.png)"
