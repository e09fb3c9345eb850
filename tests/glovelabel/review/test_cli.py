"""`glovelabel review` refusals: one line on stderr, exit 2, no traceback."""

import os
import subprocess
import sys
from pathlib import Path

import h5py

from glovelabel.review.session import ReviewSession
from glovelabel.shards.schema import SCHEMA_VERSION

REPO = Path(__file__).resolve().parents[3]


def _cli(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "glovelabel.cli", "review", *map(str, args)], capture_output=True,
                          text=True, cwd=REPO, env=env, stdin=subprocess.DEVNULL, timeout=120)


def _one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_missing_file_wrong_version_locked_and_bad_config(tmp_path, shard):
    _one_line_error(_cli(tmp_path / "nope.h5"), "nope.h5", "no such shard")
    bad = tmp_path / "bad.toml"
    bad.write_text('[keys]\nacept = "a"\n')
    _one_line_error(_cli(shard, "--keys", bad), "bad.toml", "unknown key id(s) acept")
    s = ReviewSession([shard])
    try:
        _one_line_error(_cli(shard), "in use by glovelabel review rec01-00000.h5", f"pid {os.getpid()}")
    finally:
        s.close()
    with h5py.File(shard, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    _one_line_error(_cli(shard), "rec01-00000.h5", f"unsupported schema_version {SCHEMA_VERSION + 1}")
