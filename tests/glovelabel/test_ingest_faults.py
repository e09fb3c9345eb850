"""Fault injection (issue 18): ``glovelabel ingest`` killed with SIGKILL at 13 points spread over
a run (while frames come, while a shard is renamed into place, around the run record and the
manifest). After every kill ``glovelabel validate`` must not say OK, and a rerun must give the
uninterrupted run's result bit for bit: every chunk's stored bytes, every dataset, every
attribute except the creation time, the run record and the manifest (but its time).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from glovelabel.cliutil import run_app
from glovelabel.ingest import IngestOptions, ingest

_spec = importlib.util.spec_from_file_location("faults_blobs", Path(__file__).parent / "ingest" / "blobs.py")
blobs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blobs)

REPO = Path(__file__).resolve().parents[2]
N, SHARD_FRAMES = 20, 7  # shards of 7, 7 and 6 frames

# The child process: an ingest that SIGKILLs itself at the chosen point (nothing is cleaned up).
CHILD = r"""
import os, signal, sys
from glovelabel.ingest import IngestOptions, ingest
rec, out, where, k = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
calls = {"n": 0}
def die():
    os.kill(os.getpid(), signal.SIGKILL)
def kill_on_call(module, name):
    real = getattr(module, name)
    def wrapped(*a, **kw):
        calls["n"] += 1
        if calls["n"] == k:
            die()
        return real(*a, **kw)
    setattr(module, name, wrapped)
on_frame = None
if where == "frame":
    on_frame = lambda n, idx: die() if n == k else None
elif where == "rename":  # os.replace of a finished shard, on the commit thread (not the JSON files')
    import types
    import glovelabel.shards.writer as w
    proxy = types.SimpleNamespace(**{n: getattr(os, n) for n in dir(os) if not n.startswith("__")})
    def replace(a, b):
        calls["n"] += 1
        if calls["n"] == k:
            die()
        return os.replace(a, b)
    proxy.replace = replace
    w.os = proxy
elif where == "record":  # 1: the unfinished record before the first shard, 2: the final one
    import glovelabel.ingest.writer as w
    kill_on_call(w, "write_json")
elif where == "manifest":
    import glovelabel.manifest as m
    kill_on_call(m, "write_json")
ingest(rec, IngestOptions(out_dir=out, shard_frames=%d), progress=False, on_frame=on_frame)
""" % SHARD_FRAMES

KILLS = [("frame", 1), ("frame", 4), ("frame", 7), ("frame", 8), ("frame", 12), ("frame", 15), ("frame", 19),
         ("frame", 20), ("rename", 1), ("rename", 3), ("record", 1), ("record", 2), ("manifest", 1)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("faults")
    rec = d / "gloves.mkv"
    blobs.write_recording(rec, N, h=120, w=160)
    ref = d / "ref"
    ingest(rec, IngestOptions(out_dir=str(ref), shard_frames=SHARD_FRAMES), progress=False)
    return rec, ref


def _content(f: h5py.File) -> dict:
    """Everything in a shard but its creation time: attributes, and per dataset its attributes,
    dtype, shape and the stored bytes of every chunk (a vlen dataset's elements)."""
    out = {"attrs": {k: np.asarray(v).tolist() for k, v in f.attrs.items() if k != "created"}}
    for name, d in f.items():
        entry = {"attrs": {k: np.asarray(v).tolist() for k, v in d.attrs.items()}, "dtype": str(d.dtype),
                 "shape": d.shape}
        if h5py.check_vlen_dtype(d.dtype) is not None:
            entry["data"] = [bytes(d[i]) for i in range(d.shape[0])]
        elif d.chunks and d.chunks[0] == 1:
            entry["data"] = [d.id.read_direct_chunk((i,) + (0,) * (d.ndim - 1))[1] for i in range(d.shape[0])]
        else:
            entry["data"] = d[()].tobytes()
        out[name] = entry
    return out


def _folder(out: Path) -> dict:
    files = sorted(p.name for p in out.iterdir())
    doc = {"files": files}
    for p in sorted(out.glob("*.h5")):
        with h5py.File(p, "r") as f:
            doc[p.name] = _content(f)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest.pop("created")
    doc["manifest"] = manifest
    doc["record"] = json.loads((out / "gloves.ingest.json").read_text())
    doc["model"] = (out / "gloves.colour.json").read_text()
    return doc


@pytest.mark.slow
@pytest.mark.parametrize("where, k", KILLS, ids=[f"{w}{k}" for w, k in KILLS])
def test_a_killed_ingest_never_validates_and_its_rerun_is_the_uninterrupted_result(reference, tmp_path, where, k,
                                                                                  capsys):
    from glovelabel.cli import app

    rec, ref = reference
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-c", CHILD, str(rec), str(out), where, str(k)], capture_output=True,
                       text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == -9, (where, k, r.returncode, r.stderr[-2000:])  # it was killed, not finished
    if out.exists() and any(out.glob("*.h5")):
        code = run_app(app, ["validate", str(out)])
        io = capsys.readouterr()
        assert code == 2 and ": OK" not in io.out, (where, k, io.out)
    # (no shard at all: nothing to validate, and validate says "no shards found", exit 2)
    res = ingest(rec, IngestOptions(out_dir=str(out), shard_frames=SHARD_FRAMES), progress=False)
    assert res.n_frames == N
    assert run_app(app, ["validate", str(out)]) == 0
    assert capsys.readouterr().out.count(": OK") == 3
    assert _folder(out) == _folder(ref)
