"""Makes ``helpers.py`` importable as ``shard_helpers`` (pytest runs with --import-mode=importlib,
where test files cannot import their siblings)."""

import importlib.util
import sys
from pathlib import Path

if "shard_helpers" not in sys.modules:
    _spec = importlib.util.spec_from_file_location("shard_helpers", Path(__file__).with_name("helpers.py"))
    _mod = importlib.util.module_from_spec(_spec)
    sys.modules["shard_helpers"] = _mod
    _spec.loader.exec_module(_mod)
