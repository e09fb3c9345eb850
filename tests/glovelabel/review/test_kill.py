"""SIGKILL a reviewer mid-session: the journal replays with every verdict and finished stroke,
only the stroke in progress is lost, the shard is intact and the dead reviewer's lock is taken over."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py

from glovelabel.review.session import ReviewSession
from glovelabel.shards import Status, validate_shard

REPO = Path(__file__).resolve().parents[3]


def test_sigkill_mid_session_loses_only_the_stroke_in_progress(shard):
    with h5py.File(shard) as f:
        original = f["labels"][:]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.Popen([sys.executable, str(Path(__file__).with_name("reviewer_proc.py")), str(shard)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    try:
        lines = []
        while not lines or lines[-1] != "mid-stroke":
            line = p.stdout.readline()
            assert line, f"reviewer ended early: {p.stderr.read()[-2000:]}"
            lines.append(line.strip())
        os.kill(p.pid, signal.SIGKILL)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL
    assert validate_shard(shard) == []  # the shard itself was never written by the reviewer
    s = ReviewSession([shard])
    st = s.shards[0]
    assert st.took_over is not None and st.took_over.pid == p.pid
    assert [s.status(s.frames[k]) for k in range(3)] == [Status.ACCEPTED, Status.ACCEPTED, Status.EDITED]
    lab = s.labels(s.frames[2])
    assert lab[20, 65] != original[2][20, 65]  # the finished stroke is there
    assert (lab[80, 55:75] == original[2][80, 55:75]).all()  # the stroke in progress is not
    assert s.current.index == 2
    s.close()
    with h5py.File(shard) as f:
        assert f["status"][:3].tolist() == [1, 1, 3]
