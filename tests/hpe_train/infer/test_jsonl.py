"""joints.jsonl: the documented layout, validated; the writer renames only when complete."""

from __future__ import annotations

import json

import numpy as np
import pytest

from glovelabel.errors import InputError
from hpe_train.fit.estimator import HandEstimate
from hpe_train.infer.jsonl import KEYS, JsonlWriter, frame_record, read_jsonl, validate_record


def _hand(side, pixels, failure=None):
    j = np.arange(63, dtype=float).reshape(21, 3) + 100
    return HandEstimate(side, None if failure else j, None if failure else j[:, :2] / 2, pixels, 0.5, failure)


def test_record_layout_sorted_by_pixels():
    rec = frame_record(7, "00007.png", 0.25, [_hand("right", 300), _hand("left", 900)], [_hand("left", 50, "crop_empty")])
    assert tuple(rec) == KEYS and validate_record(rec) is None
    assert [h["hand"] for h in rec["hands"]] == ["left", "right"]
    assert rec["hands"][0]["pixels"] == 900 and len(rec["hands"][0]["joints_mm"]) == 21
    assert rec["hands"][0]["joints_mm"][1] == [103.0, 104.0, 105.0]
    assert rec["failure"] == "crop_empty" and rec["hand_failures"] == [{"hand": "left", "failure": "crop_empty",
                                                                        "pixels": 50}]
    json.dumps(rec)  # plain JSON types only


def test_no_hand_and_failed_frames_name_their_reason():
    rec = frame_record(0, None, float("nan"), [], [])
    assert rec["failure"] == "no_hand" and rec["hands"] == [] and rec["timestamp"] is None
    assert validate_record(rec) is None
    rec = frame_record(1, None, 0.0, [], [_hand("right", 400, "hand_at_border"), _hand("left", 90, "com_invalid")])
    assert rec["failure"] == "hand_at_border" and validate_record(rec) is None


@pytest.mark.parametrize("edit, message", [
    (lambda r: r.pop("failure"), "must have the keys"),
    (lambda r: r.update(extra=1), "nothing else"),
    (lambda r: r.update(frame=-1), "frame must be"),
    (lambda r: r["hands"][0].update(hand="both"), "hand must be"),
    (lambda r: r["hands"][0]["joints_mm"].pop(), "21 lists of 3"),
    (lambda r: r["hands"][0]["joints_px"][0].append(1.0), "21 lists of 2"),
    (lambda r: r["hands"][0].update(score=2.0), "score must be"),
    (lambda r: r["hands"].reverse(), "sorted by pixels"),
    (lambda r: r.update(failure="garbage"), "failure must be"),
    (lambda r: r.update(hands=[], failure=None), "must name its failure"),
])
def test_validator_catches_each_deviation(edit, message):
    rec = frame_record(3, None, 0.1, [_hand("right", 300), _hand("left", 900)], [])
    edit(rec)
    err = validate_record(rec)
    assert err is not None and message in err


def test_design_layout_without_the_optional_keys_is_valid():
    rec = frame_record(3, None, 0.1, [_hand("left", 900)], [])
    del rec["timestamp"], rec["hand_failures"]
    assert validate_record(rec) is None


def test_writer_is_atomic_and_read_back(tmp_path):
    path = tmp_path / "joints.jsonl"
    with pytest.raises(RuntimeError):
        with JsonlWriter(path) as w:
            w.write(frame_record(0, None, 0.0, [], []))
            raise RuntimeError("killed")
    assert not path.exists()
    with JsonlWriter(path) as w:
        for i in range(3):
            w.write(frame_record(i, f"{i}.png", i / 30, [_hand("left", 500)], []))
    recs = read_jsonl(path)
    assert [r["frame"] for r in recs] == [0, 1, 2] and recs[2]["source"] == "2.png"
    path.write_text(path.read_text() + '{"frame": 3}\n')
    with pytest.raises(InputError, match="line 4: a line must have the keys"):
        read_jsonl(path)
