#!/usr/bin/env bash
# `make demo`: the main job on the bundled sample. Extended as the pipeline grows.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
$PY tools/make_sample.py
