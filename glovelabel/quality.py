"""Per-frame quality signals of the auto-labels, and what they say about a recording.

A colour threshold cannot tell when it is wrong: a glove lost as the light changes, or a
look-alike object labelled as the glove, still gives plausible pixel fractions (issue 17). The
labeller therefore records, per frame and glove, what it saw (:func:`quality_row`, one float32
row of :data:`COLUMNS`, stored in the shard's ``quality`` dataset), and :func:`warnings` reads a
recording's rows for stretches that look wrong. The rows depend on their frame alone, so
ingest still labels frames in parallel; everything across frames happens here, afterwards.

Columns, per glove (``left_*``, ``right_*``):

* ``px``: labelled pixels;
* ``depth_drop``: fraction of the glove's colour blob that depth took away (the refinement to
  the blob's depth, R_D): a blob that is mostly not at one depth is not a hand;
* ``rival``: the next-largest blob of the glove's colour over the chosen blob's pixels (near
  1: another object of that colour, or the glove split, nearly won);
* ``cx``, ``cy``: centre of the labelled box, pixels (NaN when the glove is not labelled);
* ``core``: fraction of the blob's pixels in the central half of the glove's hue interval
  (the colour-distance margin: a look-alike a few hue units off fills the interval's edge;
  with ``LabelParams.core_min`` > 0 only, NaN otherwise: it costs a colour conversion of the
  blob per frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from glovelabel.camera import CV_SCALAR_SHAPES
from glovelabel.masks import LEFT, RIGHT

SIDES = {LEFT: "left", RIGHT: "right"}
FIELDS = ("px", "depth_drop", "rival", "cx", "cy", "core")
_NF = len(FIELDS)
COLUMNS = tuple(f"{name}_{f}" for name in SIDES.values() for f in FIELDS)
DATASET = "quality"

#: warnings: a glove lost for at least this many frames in a row (frames of the shard, after --every)
LOST_RUN = 5
#: a label whose box centre moves less than STATIC_PX and whose area changes less than
#: STATIC_AREA (relative) from frame to frame for STATIC_RUN frames: a hand is never that still
STATIC_RUN, STATIC_PX, STATIC_AREA = 30, 0.5, 0.01
#: depth took more than this fraction of the blob away / a rival blob this large (relative)
DEPTH_DROP, RIVAL = 0.5, 0.6
#: area against the median of the NEIGHBOURS frames on each side: below 1/AREA_JUMP or above AREA_JUMP
AREA_JUMP, NEIGHBOURS = 2.5, 7
#: a warning names at most this many stretches (then "and N more")
MAX_STRETCHES = 6


def quality_row(labels: np.ndarray, blobs: dict, found: dict) -> np.ndarray:
    """The :data:`COLUMNS` row (float32) of one labelled frame: ``labels`` HxW (0/1/2),
    ``blobs`` side -> the refined :data:`glovelabel.masks.Blob` (frame pixels), ``found`` side
    -> (the blob's pixels before refinement, the largest other blob's pixels, the blob's
    core fraction)."""
    row = np.full(len(COLUMNS), np.nan, np.float32)
    for k, side in enumerate(SIDES):
        n_blob, n_rival, core = found.get(side, (0, 0, np.nan))
        px = 0
        if side in blobs:
            (x, y, w, h), _ = blobs[side]
            px = _count(labels[y:y + h, x:x + w], side)
            if px:
                row[_NF * k + 3:_NF * k + 5] = (x + w / 2.0, y + h / 2.0)
        row[_NF * k] = px
        row[_NF * k + 1] = 1.0 - px / n_blob if n_blob else 0.0
        row[_NF * k + 2] = n_rival / n_blob if n_blob else 0.0
        row[_NF * k + 5] = core
    return row


def _count(region: np.ndarray, value: int) -> int:
    """Pixels of ``region`` (uint8) equal to ``value``: cv2 (no GIL, no temporary bool array)
    except for the shapes OpenCV's binding reads as a Scalar."""
    if region.shape in CV_SCALAR_SHAPES or region.size == 0:
        return int(np.count_nonzero(region == value))
    return cv2.countNonZero(cv2.compare(region, value, cv2.CMP_EQ))


def _runs(flags: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """(first, last) positions of the runs of True at least ``min_len`` long."""
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
    return [(int(a), int(b) - 1) for a, b in zip(starts, ends, strict=True) if b - a >= min_len]


def _static(q: np.ndarray, k: int) -> np.ndarray:
    """Per frame: the glove's label did not move nor change size since the previous frame."""
    px, cx, cy = q[:, _NF * k], q[:, _NF * k + 3], q[:, _NF * k + 4]
    out = np.zeros(len(q), bool)
    if len(q) > 1:
        with np.errstate(invalid="ignore", divide="ignore"):
            still = (np.hypot(np.diff(cx), np.diff(cy)) < STATIC_PX) & \
                (np.abs(np.diff(px)) <= STATIC_AREA * np.maximum(px[1:], 1)) & (px[1:] > 0)
        out[1:] = still
    return out


def _jumps(px: np.ndarray) -> np.ndarray:
    """Per frame: the area is far from the median of its neighbours' (frames with the glove)."""
    out = np.zeros(len(px), bool)
    for i in range(len(px)):
        nb = np.concatenate([px[max(0, i - NEIGHBOURS):i], px[i + 1:i + 1 + NEIGHBOURS]])
        nb = nb[nb > 0]
        if px[i] > 0 and len(nb) >= 3:
            med = float(np.median(nb))
            out[i] = px[i] > AREA_JUMP * med or px[i] * AREA_JUMP < med
    return out


@dataclass(frozen=True)
class Finding:
    """One kind of trouble of one glove: the source frame stretches (first, last) it covers
    and how many of the recording's (stored) frames they hold."""

    side: str
    kind: str  #: "lost", "never", "static", "depth", "rival", "jump"
    stretches: tuple[tuple[int, int], ...]
    n_frames: int

    def message(self) -> str:
        what = {"lost": "lost (no label)", "never": "never labelled",
                "static": "label did not move: a static look-alike object may be labelled",
                "depth": "blob mostly rejected by depth (not at one depth: not a hand?)",
                "rival": "another blob of its colour nearly as large (look-alike or split glove)",
                "jump": "label area jumps against its neighbours"}[self.kind]
        shown = ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in self.stretches[:MAX_STRETCHES])
        more = f" and {len(self.stretches) - MAX_STRETCHES} more" if len(self.stretches) > MAX_STRETCHES else ""
        return f"{self.side.upper()} glove {what}: frames {shown}{more} ({self.n_frames} frames)"


def findings(q: np.ndarray, source_index: np.ndarray) -> list[Finding]:
    """What looks wrong in one recording's quality rows ``q`` (N x len(COLUMNS), frames in
    source order; ``source_index`` their source frame indices), per glove."""
    q = np.asarray(q, np.float64).reshape(-1, len(COLUMNS))
    si = np.asarray(source_index)
    out: list[Finding] = []
    if not len(q):
        return out

    def add(side: str, kind: str, flags: np.ndarray, min_len: int = 1) -> None:
        runs = _runs(flags, min_len)
        if runs:
            out.append(Finding(side, kind, tuple((int(si[a]), int(si[b])) for a, b in runs),
                               sum(b - a + 1 for a, b in runs)))

    for k, side in enumerate(SIDES.values()):
        px = q[:, _NF * k]
        if not (px > 0).any():
            out.append(Finding(side, "never", ((int(si[0]), int(si[-1])),), len(q)))
            continue
        add(side, "lost", px == 0, LOST_RUN)
        add(side, "static", _static(q, k), STATIC_RUN)
        add(side, "depth", (px > 0) & (q[:, _NF * k + 1] > DEPTH_DROP))
        add(side, "rival", (px > 0) & (q[:, _NF * k + 2] > RIVAL), 3)
        add(side, "jump", _jumps(px))
    return out


#: kinds that make an ingest summary warn (the others are counted by ``glovelabel info``)
WARN_KINDS = ("never", "lost", "static", "depth")


def warnings(q: np.ndarray, source_index: np.ndarray) -> list[str]:
    """One line per :func:`findings` entry of a kind in :data:`WARN_KINDS`, naming the frames."""
    return [f.message() for f in findings(q, source_index) if f.kind in WARN_KINDS]


#: suspicion weights (glovelabel.review.suspicion) of a frame inside a finding's stretch
SUSPICION = {"static": 1.0, "depth": 0.8, "rival": 0.5}


def frame_flags(q: np.ndarray, source_index: np.ndarray) -> list[list[tuple[float, str]]]:
    """Per frame of ``q``: the (weight, reason) suspicion terms of the findings whose stretches
    hold it (kinds in :data:`SUSPICION`), for the reviewer's queue."""
    si = np.asarray(source_index)
    out: list[list[tuple[float, str]]] = [[] for _ in range(len(si))]
    why = {"static": "label has not moved for {n} frames (static look-alike?)",
           "depth": "blob mostly rejected by depth", "rival": "a rival blob of its colour nearly as large"}
    for f in findings(q, si):
        if f.kind not in SUSPICION:
            continue
        for a, b in f.stretches:
            hit = np.flatnonzero((si >= a) & (si <= b))
            for i in hit:
                out[i].append((SUSPICION[f.kind], f"{f.side} {why[f.kind].format(n=len(hit))} (ingest quality)"))
    return out


def summary(q: np.ndarray, source_index: np.ndarray) -> dict:
    """JSON-friendly per-glove summary for ``glovelabel info``: frames labelled, median pixels,
    mean depth rejection, flagged frames per kind, and every finding's message."""
    q = np.asarray(q, np.float64).reshape(-1, len(COLUMNS))
    f = findings(q, source_index)
    out: dict = {"frames": int(len(q))}
    for k, side in enumerate(SIDES.values()):
        px = q[:, _NF * k]
        have = px > 0
        out[side] = {"frames_labelled": int(have.sum()),
                     "median_px": float(np.median(px[have])) if have.any() else 0.0,
                     "mean_depth_drop": float(q[have, _NF * k + 1].mean()) if have.any() else 0.0,
                     "flagged": {x.kind: x.n_frames for x in f if x.side == side}}
    out["findings"] = [x.message() for x in f]
    return out
