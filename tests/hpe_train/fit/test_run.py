"""``hpe-train fit`` on seg shards: joints.jsonl layout, both hands, failures, exit code 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from glovelabel.shards import ShardMeta, ShardWriter
from glovelabel.synth import HandInstance, Scene, render
from glovelabel.synth.hand import forward_kinematics, theta_from
from hpe_train.cli import app
from glovelabel.cliutil import run_app
from tests.hpe_train.fit.conftest import FINGERS_DEG, INTR

FAST = ["--preset", "thesis", "--iterations", "3", "--all-iterations", "0", "--scale", "1", "-q"]
LEFT = theta_from((-0.09, 0.02, 0.45), (10, -15, 5), FINGERS_DEG)
RIGHT = theta_from((0.08, 0.0, 0.5), (0, 10, 0), FINGERS_DEG)


def _write(path, frames, rec="rec-a"):
    meta = ShardMeta(recording_id=rec, subject_id="s1", source_file=f"{rec}.mkv", source_sha256="0" * 64,
                     intrinsics=INTR)
    with ShardWriter(path, meta, color_format="none") as wr:
        for k, (depth, labels) in enumerate(frames):
            wr.append(depth, labels, None, source_index=k, timestamp=k / 30)
    return path


@pytest.fixture(scope="module")
def two_hands():
    r = render(Scene(hands=(HandInstance(theta=tuple(LEFT)), HandInstance(theta=tuple(RIGHT), side="right"))),
               INTR, want_color=False)
    return r.depth, r.labels


def test_fit_writes_every_hand_of_every_frame(tmp_path, two_hands):
    depth, labels = two_hands
    empty = np.zeros_like(labels)
    shard = _write(tmp_path / "rec-a-00000.h5", [(depth, labels), (depth, empty), (depth, labels)])
    out = tmp_path / "out"
    assert run_app(app, ["fit", str(shard), "-o", str(out), *FAST]) == 0
    lines = [json.loads(s) for s in (out / "joints.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in lines] == [0, 1, 2]
    assert lines[0]["source"] == "rec-a-00000.h5#0" and lines[0]["failure"] is None
    assert lines[1]["hands"] == [] and lines[1]["failure"] == "no_hand_pixels"
    hands = lines[0]["hands"]
    assert sorted(h["hand"] for h in hands) == ["left", "right"]
    assert hands[0]["pixels"] >= hands[1]["pixels"]
    for h in hands:
        assert np.asarray(h["joints_mm"]).shape == (21, 3) and np.asarray(h["joints_px"]).shape == (21, 2)
        assert len(h["params"]) == 26 and set(h["penalty"]) == {"data", "intersection", "smooth", "silhouette"}
        truth = forward_kinematics(LEFT if h["hand"] == "left" else RIGHT, side=h["hand"]) * 1000.0
        # Wrist within a few cm after a 3-iteration fit from the rest pose: the right hand
        # was mirrored onto the model and back (a wrong mirror puts it ~17 cm off).
        assert np.linalg.norm(np.asarray(h["joints_mm"])[0] - truth[0]) < 45.0
    # Same seed, same file; an existing output is refused without --force.
    first = (out / "joints.jsonl").read_text()
    assert run_app(app, ["fit", str(shard), "-o", str(out), *FAST]) == 2
    assert run_app(app, ["fit", str(shard), "-o", str(out), "--force", *FAST]) == 0
    assert (out / "joints.jsonl").read_text() == first


def test_fit_exits_2_when_nothing_can_run(tmp_path, two_hands, capsys):
    depth, labels = two_hands
    shard = _write(tmp_path / "rec-b-00000.h5", [(depth, np.zeros_like(labels))] * 2, rec="rec-b")
    out = tmp_path / "out"
    assert run_app(app, ["fit", str(shard), "-o", str(out), *FAST]) == 2
    err = capsys.readouterr().err
    assert "no hand could be fitted in 2 frames" in err and len(err.strip().splitlines()) == 1
    assert not (out / "joints.jsonl").exists()
    assert run_app(app, ["fit", str(tmp_path / "missing.h5"), "-o", str(out), *FAST]) == 2
    assert run_app(app, ["fit", str(shard), "-o", str(out), "--preset", "nope"]) == 2
