"""``OUT/joints.jsonl``: one JSON object per input frame, in input order (docs/demo.md).

Layout of one line (``SCHEMA_VERSION`` 1; other tools read it, so it only grows)::

    {"frame": 12,                 source frame index (int)
     "source": "00012.png",       the frame's file name where the input has one, else null
     "timestamp": 0.4,            seconds (null where the input has none)
     "hands": [                   detected hands with joints, most segmented pixels first
       {"hand": "left",           or "right"
        "joints_mm": [[x, y, z] x 21],   MSRA order, camera space, mm, y down, z forward
        "joints_px": [[u, v] x 21],      pixels at the input's resolution
        "pixels": 5321,           segmented pixels of this hand (input resolution)
        "score": 0.41}],          the estimator's confidence in [0, 1]
     "failure": null,             null, or why a detected hand has no joints / no hand was seen:
                                  "no_hand", "com_invalid", "hand_at_border", "crop_empty"
     "hand_failures": [{"hand": "right", "failure": "hand_at_border", "pixels": 812}]}

``failure`` is "no_hand" when no hand was segmented; otherwise the reason of the first
(largest) detected hand that failed, or null when every detected hand has joints. The keys
``frame``, ``source``, ``hands`` and ``failure`` are DESIGN §11's (every writer has them);
``timestamp`` and ``hand_failures`` are the demo's additions, optional for readers.
:func:`validate_record` checks a parsed line against this layout (the tests use it).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from glovelabel.errors import InputError

SCHEMA_VERSION = 1
FAILURE_CODES = ("no_hand", "com_invalid", "hand_at_border", "crop_empty")
#: DESIGN §11's keys (every writer of joints.jsonl, e.g. ``hpe-train fit``, has them) ...
REQUIRED = ("frame", "source", "hands", "failure")
#: ... and the two the demo adds (a reader must not need them).
OPTIONAL = ("timestamp", "hand_failures")
KEYS = ("frame", "source", "timestamp", "hands", "failure", "hand_failures")
HAND_KEYS = ("hand", "joints_mm", "joints_px", "pixels", "score")


def _num(v) -> float:
    return round(float(v), 3)


def frame_record(frame: int, source: str | None, timestamp: float | None, hands: list, hand_failures: list) -> dict:
    """The line for one frame. ``hands``: HandEstimate-like objects with joints (any order;
    sorted here by pixels, largest first); ``hand_failures``: those without."""
    hands = sorted(hands, key=lambda h: -h.pixels)
    fails = sorted(hand_failures, key=lambda h: -h.pixels)
    if not hands and not fails:
        failure = "no_hand"
    else:
        failure = fails[0].failure if fails else None
    ts = None if timestamp is None or not math.isfinite(float(timestamp)) else _num(timestamp)
    return {
        "frame": int(frame), "source": source, "timestamp": ts,
        "hands": [{"hand": h.hand, "joints_mm": [[_num(v) for v in j] for j in h.joints_mm],
                   "joints_px": [[_num(v) for v in p] for p in h.joints_px], "pixels": int(h.pixels),
                   "score": _num(h.score)} for h in hands],
        "failure": failure,
        "hand_failures": [{"hand": h.hand, "failure": h.failure, "pixels": int(h.pixels)} for h in fails],
    }


def _check_points(name: str, pts, dims: int) -> str | None:
    if not (isinstance(pts, list) and len(pts) == 21 and all(isinstance(p, list) and len(p) == dims for p in pts)):
        return f"{name} must be 21 lists of {dims} numbers"
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for p in pts for v in p):
        return f"{name} holds a non-finite or non-numeric value"
    return None


def _check_hand(h) -> str | None:
    if not isinstance(h, dict) or tuple(h) != HAND_KEYS:
        return f"a hand must have exactly the keys {', '.join(HAND_KEYS)}"
    if h["hand"] not in ("left", "right"):
        return f"hand must be 'left' or 'right', got {h['hand']!r}"
    err = _check_points("joints_mm", h["joints_mm"], 3) or _check_points("joints_px", h["joints_px"], 2)
    if err:
        return err
    if not (isinstance(h["pixels"], int) and h["pixels"] > 0):
        return "pixels must be a positive integer"
    if not (isinstance(h["score"], (int, float)) and 0.0 <= h["score"] <= 1.0):
        return "score must be a number in [0, 1]"
    return None


def validate_record(rec) -> str | None:
    """None when ``rec`` (one parsed line) follows the layout above, else what is wrong."""
    if not isinstance(rec, dict) or not set(REQUIRED) <= set(rec) <= set(KEYS):
        return f"a line must have the keys {', '.join(REQUIRED)} (and may have {', '.join(OPTIONAL)}), nothing else"
    if not (isinstance(rec["frame"], int) and rec["frame"] >= 0):
        return "frame must be a non-negative integer"
    if rec["source"] is not None and not isinstance(rec["source"], str):
        return "source must be a string or null"
    if rec.get("timestamp") is not None and not isinstance(rec["timestamp"], (int, float)):
        return "timestamp must be a number or null"
    if not isinstance(rec["hands"], list):
        return "hands must be a list"
    for h in rec["hands"]:
        err = _check_hand(h)
        if err:
            return err
    px = [h["pixels"] for h in rec["hands"]]
    if px != sorted(px, reverse=True):
        return "hands must be sorted by pixels, largest first"
    if rec["failure"] is not None and rec["failure"] not in FAILURE_CODES:
        return f"failure must be null or one of {', '.join(FAILURE_CODES)}"
    if not rec["hands"] and rec["failure"] is None:
        return "a frame without hands must name its failure"
    fails = rec.get("hand_failures", [])
    if not (isinstance(fails, list) and all(isinstance(f, dict) and f.get("failure") in FAILURE_CODES for f in fails)):
        return "hand_failures must be a list of {hand, failure, pixels} with known failure codes"
    return None


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """Parse and validate ``joints.jsonl``; InputError naming the line on the first problem."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise InputError(path, f"line {n}: not JSON ({e.msg})") from None
        err = validate_record(rec)
        if err:
            raise InputError(path, f"line {n}: {err}")
        out.append(rec)
    return out


class JsonlWriter:
    """Append frame lines to ``path`` through ``<path>.partial``, renamed onto ``path`` by
    :meth:`close` (so a killed run never leaves a truncated joints.jsonl under the final name).
    A context manager; an exception inside ``with`` keeps the partial file for inspection."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self._f = open(self.partial, "w", encoding="utf-8")
        self.lines = 0

    def write(self, record: dict) -> None:
        self._f.write(json.dumps(record, separators=(",", ":")) + "\n")
        self.lines += 1

    def close(self) -> None:
        if self._f.closed:
            return
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        os.replace(self.partial, self.path)

    def __enter__(self) -> "JsonlWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._f.close()
