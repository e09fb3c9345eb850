"""Makes ``helpers.py`` importable as ``review_helpers`` (pytest runs with --import-mode=importlib,
where test files cannot import their siblings) and gives the ``shard`` fixture."""

import importlib.util
import sys
from pathlib import Path

import pytest

if "review_helpers" not in sys.modules:
    _spec = importlib.util.spec_from_file_location("review_helpers", Path(__file__).with_name("helpers.py"))
    _mod = importlib.util.module_from_spec(_spec)
    sys.modules["review_helpers"] = _mod
    _spec.loader.exec_module(_mod)

from review_helpers import write_review_shard  # noqa: E402


@pytest.fixture
def shard(tmp_path):
    return write_review_shard(tmp_path / "rec01-00000.h5")
