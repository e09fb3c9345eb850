#!/usr/bin/env bash
# `make demo`: the project end to end on the bundled sample, on CPU, with the SHIPPED models:
#   bundled sample recording -> glovelabel ingest (automatic glove colours, §3.2 auto-labels)
#   -> glovelabel validate / info -> the shipped HandSeg (models/handseg-8.pt) scored against the
#   renderer's ground-truth labels -> hpe-train demo (both hands, 3D joints, overlay video) ->
#   the joints scored against the sample's ground-truth joints.
# DEMO_TRAIN=1 also runs the old short HandSeg training on the auto labels (it trains and
# evaluates on the same 2.5 s recording: it shows the training chain, not a usable model).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${DEMO_OUT:-runs/demo}
EPOCHS=${DEMO_EPOCHS:-8}
GL="$PY -m glovelabel.cli"
HT="$PY -m hpe_train.cli"

echo "== 1/5 bundled sample (datasets/sample/, made by 'make sample' when missing)"
$PY tools/make_sample.py

echo "== 2/5 glovelabel ingest datasets/sample/sample.mov -> $OUT/shards"
$GL ingest datasets/sample/sample.mov -o "$OUT/shards" --recording-id sample --subject demo --force
$GL validate "$OUT/shards"
$GL info "$OUT/shards"

echo "== 3/5 the shipped HandSeg (models/handseg-8.pt) against the renderer's ground-truth labels"
$PY -m hpe_train.seg.synthdata gt-shards "$OUT/shards" datasets/sample/sample.gt.h5 "$OUT/gt-shards" --force
$HT seg eval --checkpoint models/handseg-8.pt --data "$OUT/gt-shards" --out "$OUT/seg-report" --force --quiet
sed -n '1,30p' "$OUT/seg-report/report.md"

echo "== 4/5 hpe-train demo datasets/sample/sample.mov -o $OUT/demo (shipped HandSeg + CrossInfoMobileNet)"
$HT demo datasets/sample/sample.mov -o "$OUT/demo" --force --quiet

echo "== 5/5 the demo's joints against the sample's ground-truth joints"
$PY -m hpe_train.infer.score "$OUT/demo/joints.jsonl" datasets/sample/sample.gt.h5 | tee "$OUT/demo/pose-score.md"

if [ "${DEMO_TRAIN:-0}" = 1 ]; then
  echo "== optional: a short HandSeg-8 training on the auto labels ($EPOCHS epochs)"
  rm -rf "$OUT/handseg-8"
  $HT seg train --data "$OUT/shards" --model handseg-8 --out "$OUT/handseg-8" --epochs "$EPOCHS" \
    --include-unreviewed --val-fraction 0 --workers 0 --cache \
    --lr 2e-3 --batch-size 16 --lr-schedule cosine --class-weights auto
  $HT seg eval --checkpoint "$OUT/handseg-8/best.pt" --data "$OUT/gt-shards" --out "$OUT/report" --force --quiet
  echo "short-training report: $OUT/report/report.md"
fi
echo
echo "demo done:"
echo "  shards (auto labels)        $OUT/shards"
echo "  HandSeg scores vs truth     $OUT/seg-report/report.md"
echo "  joints per frame            $OUT/demo/joints.jsonl   (layout: docs/demo.md)"
echo "  pose error vs truth         $OUT/demo/pose-score.md"
echo "  overlay video               $OUT/demo/overlay.mp4    (stills: $OUT/demo/stills/)"
echo "  timings                     $OUT/demo/summary.json"
