"""``OUT/joints.jsonl`` (DESIGN §11): one JSON object per input frame, in input order.

``{"frame", "source", "hands": [{"hand", "joints_mm", "joints_px", "pixels", "score",
"params", "penalty"}], "failure", "hand_failures"}``; hands sorted by pixel count (dominant
first). Kept small and apart from the PSO code so the demo (issue 15) can share or replace it.
The file is written beside its final name and renamed onto it only when every frame is in
(``glovelabel.atomic``): a killed run leaves no partial joints.jsonl.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Iterator

import numpy as np

from glovelabel.atomic import atomic_path

JOINTS_NAME = "joints.jsonl"


def _rounded(a, digits: int) -> list | None:
    return None if a is None else np.round(np.asarray(a, dtype=np.float64), digits).tolist()


def hand_record(e) -> dict:
    """One ``hands[]`` entry of a fitted ``HandEstimate`` (mm to 0.01, pixels to 0.01)."""
    rec = {"hand": e.hand, "joints_mm": _rounded(e.joints_mm, 2), "joints_px": _rounded(e.joints_px, 2),
           "pixels": int(e.pixels), "score": round(float(e.score), 4)}
    if e.params is not None:
        rec["params"] = _rounded(e.params, 6)
    terms = {k[:-5]: round(float(v), 4) for k, v in e.extra.items() if k.endswith("_term")}
    if terms:
        rec["penalty"] = terms
    return rec


def frame_record(frame: int, source: str | None, estimates) -> dict:
    """The line of one frame: fitted hands sorted by pixel count; ``failure`` None when a hand
    was fitted, else the first hand's reason (or ``no_hand_pixels`` with no hand at all);
    ``hand_failures`` names each hand that was present but not fitted."""
    fitted = sorted((e for e in estimates if e.failure is None), key=lambda e: -e.pixels)
    failed = {e.hand: e.failure for e in estimates if e.failure is not None}
    failure = None if fitted else (next(iter(failed.values())) if failed else "no_hand_pixels")
    return {"frame": int(frame), "source": source, "hands": [hand_record(e) for e in fitted],
            "failure": failure, "hand_failures": failed}


@contextlib.contextmanager
def joints_writer(out_dir: str | Path) -> Iterator:
    """Yield ``write(record)``; OUT/joints.jsonl appears (atomically) when the block ends."""
    path = Path(out_dir) / JOINTS_NAME
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        yield lambda rec: f.write(json.dumps(rec, separators=(",", ":")) + "\n")
