# Every target works from a fresh clone: it runs `setup` first when needed.
SHELL := /bin/bash
PY := .venv/bin/python
STAMP := .venv/.installed
VARIANTS ?= 8
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup test test-slow demo sample bench lint train-seg train-pose models clean

setup: $(STAMP)

# torch==2.13.0 is pinned first so pip takes the CPU build lying on this machine and never
# resolves the bare `torch` requirement to a multi-GB CUDA build.
$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

test: setup
	$(PY) -m pytest -q -m "not slow"

test-slow: setup
	$(PY) -m pytest -q -m slow || [ $$? -eq 5 ]  # 5: no slow tests collected

sample: setup
	$(PY) tools/make_sample.py

demo: setup
	bash tools/demo.sh

bench: setup
	@for f in tools/bench/bench_*.py; do echo "== $$f"; $(PY) $$f || exit 1; done

lint: setup
	$(PY) -m ruff check glovelabel hpe_train tools tests

train-seg: setup
	bash tools/train_seg.sh $(VARIANTS)

train-pose: setup
	bash tools/train_pose.sh

# The shipped models/ (HandSeg + CrossInfoMobileNet on synthetic data, CPU, resumable; docs/models.md).
models: setup
	nice -n 15 bash tools/train_models.sh

clean:
	rm -rf runs out .pytest_cache .ruff_cache
