"""The registry is filled by the family modules the package imports; it imports nothing back."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import hpe_train.models.registry as registry


def test_importing_only_the_registry_lists_every_family(repo_root):
    code = "from hpe_train.models.registry import list_models; print(' '.join(list_models()))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(repo_root)}, check=True).stdout.split()
    assert {"handseg-8", "crossinfonet", "crossinfomobilenet-640"} <= set(out)
    assert out.index("handseg-8") < out.index("crossinfonet") < out.index("crossinfomobilenet-640")


def test_registry_imports_nothing_of_hpe_train():
    tree = ast.parse(Path(registry.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [n for n in names if n.startswith("hpe_train")], names
