"""Which frames to look at first: a suspicion score per frame, with the reasons that make it.

Each hand's mask in each frame is summarised (:class:`HandStats`); a frame is suspicious when
its masks disagree with its neighbours' (the previous and next frame of the same shard: an area
or centroid jump, left and right swapped) or look wrong on their own (several blobs, holes,
thin, empty, touching the image border). The score is a sum of weighted terms; every term that
adds to it comes with a sentence, so the reviewer sees why a frame is at the top of the queue.

The stored labels are the ingest's cleaned-up labels (largest blob per hand, DESIGN §2), so
"several blobs / holes" counts what is in the shard now (after a reviewer's edit, say), not the
raw colour mask before clean-up, which shards do not keep.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from glovelabel.masks import HANDS, components, count_holes, shrink

#: score terms (weights): an empty hand where the neighbours have one; a swap of the hands;
#: an area or centroid jump (scaled by its size); one per extra blob / hole; thin; at the border
WEIGHTS = {"empty": 1.0, "swap": 1.5, "area": 0.5, "move": 1.0, "blobs": 0.3, "holes": 0.2, "thin": 0.5,
           "border": 0.3}
AREA_JUMP = 0.25  #: relative area change against the neighbours' mean that starts to count
MOVE_JUMP = 0.03  #: centroid move, as a fraction of the image diagonal, that starts to count
MIN_AREA_PX = 30  #: a hand with fewer pixels is "empty"
_NAMES = {1: "left", 2: "right"}


@dataclass(frozen=True)
class HandStats:
    """One hand's mask in one frame: ``area`` px, centroid (``cx``, ``cy``) px (NaN when empty),
    8-connected ``blobs``, ``holes``, ``thin`` (a 2-px erosion leaves under a quarter of it),
    ``border`` (it touches the image edge)."""

    area: int
    cx: float
    cy: float
    blobs: int
    holes: int
    thin: bool
    border: bool

    @property
    def present(self) -> bool:
        return self.area >= MIN_AREA_PX


def hand_stats(labels: np.ndarray, cls: int) -> HandStats:
    full = labels == cls
    bx, by, bw, bh = cv2.boundingRect(full.view(np.uint8))
    if bw == 0:
        return HandStats(0, float("nan"), float("nan"), 0, 0, False, False)
    # everything below on the hand's box grown by 3 px (clipped at the image edge, where the
    # erosion treats outside as mask, as on the whole frame): the same numbers, a fraction of
    # the pixels
    H, W = full.shape
    x0, y0, x1, y1 = max(0, bx - 3), max(0, by - 3), min(W, bx + bw + 3), min(H, by + bh + 3)
    m = full[y0:y1, x0:x1]
    area = int(np.count_nonzero(m))
    ys, xs = np.nonzero(m)
    blobs = sum(1 for _ in components(m.view(np.uint8), min_area=MIN_AREA_PX // 3)) or 1
    border = bx == 0 or by == 0 or bx + bw == W or by + bh == H
    thin = area >= MIN_AREA_PX and np.count_nonzero(shrink(m, 2)) < 0.25 * area
    return HandStats(area, float(xs.mean()) + x0, float(ys.mean()) + y0, blobs, count_holes(m, min_area=4),
                     bool(thin), bool(border))


def frame_stats(labels: np.ndarray) -> tuple[HandStats, HandStats]:
    """(left, right) :class:`HandStats` of one label map."""
    return hand_stats(labels, HANDS[0]), hand_stats(labels, HANDS[1])


@dataclass(frozen=True)
class Suspicion:
    """A frame's score (0 = nothing odd) and the reasons, largest term first."""

    score: float
    reasons: tuple[str, ...]

    def explain(self) -> str:
        return "; ".join(self.reasons) if self.reasons else "nothing unusual"


def _own_terms(cls: int, s: HandStats) -> list[tuple[float, str]]:
    name, out = _NAMES[cls], []
    if not s.present:
        return out
    if s.blobs > 1:
        out.append((WEIGHTS["blobs"] * (s.blobs - 1), f"{name} mask has {s.blobs} blobs"))
    if s.holes:
        out.append((WEIGHTS["holes"] * s.holes, f"{name} mask has {s.holes} hole(s)"))
    if s.thin:
        out.append((WEIGHTS["thin"], f"{name} mask is thin"))
    if s.border:
        out.append((WEIGHTS["border"], f"{name} hand touches the image border"))
    return out


def _neighbour_terms(cls: int, s: HandStats, nbs: Sequence[HandStats], diag: float) -> list[tuple[float, str]]:
    name, out = _NAMES[cls], []
    have = [n for n in nbs if n.present]
    if not have:
        return out
    mean_area = float(np.mean([n.area for n in have]))
    if not s.present:
        if len(have) == len(nbs):
            out.append((WEIGHTS["empty"], f"{name} hand empty (neighbours have ~{mean_area:.0f} px)"))
        return out
    rel = (s.area - mean_area) / max(mean_area, 1.0)
    if abs(rel) > AREA_JUMP:
        out.append((WEIGHTS["area"] * min(abs(rel), 2.0), f"{name} area {rel:+.0%} vs neighbours"))
    cx, cy = np.mean([n.cx for n in have]), np.mean([n.cy for n in have])
    move = float(np.hypot(s.cx - cx, s.cy - cy))
    if move > MOVE_JUMP * diag:
        out.append((WEIGHTS["move"] * min(move / diag * 10, 1.5), f"{name} centroid {move:.0f} px off its neighbours'"))
    return out


def _swap_term(cur: tuple[HandStats, HandStats], nbs: Sequence[tuple[HandStats, HandStats]],
               diag: float) -> list[tuple[float, str]]:
    """Left and right exchanged: each hand lies where the other hand is in the neighbours."""
    full = [n for n in nbs if n[0].present and n[1].present]
    if not full or not (cur[0].present or cur[1].present):
        return []
    cen = [np.array([(n[k].cx, n[k].cy) for n in full]).mean(0) for k in (0, 1)]
    same = swap = 0.0
    for k in (0, 1):
        if cur[k].present:
            p = np.array([cur[k].cx, cur[k].cy])
            same += float(np.linalg.norm(p - cen[k]))
            swap += float(np.linalg.norm(p - cen[1 - k]))
    if swap < 0.5 * same and same > MOVE_JUMP * diag:
        return [(WEIGHTS["swap"], "left/right look swapped against the neighbours")]
    return []


def score_frames(stats: Sequence[tuple[HandStats, HandStats]], shape: tuple[int, int],
                 extra: Sequence[Sequence[tuple[float, str]]] | None = None) -> list[Suspicion]:
    """The :class:`Suspicion` of each frame of one shard, ``stats`` in frame order; ``shape``
    (H, W) pixels; ``extra``: per frame more (weight, reason) terms, e.g. the ingest's quality
    findings (:func:`glovelabel.quality.frame_flags`)."""
    diag = float(np.hypot(*shape))
    out = []
    for i, cur in enumerate(stats):
        nbs = [stats[j] for j in (i - 1, i + 1) if 0 <= j < len(stats)]
        terms = _swap_term(cur, nbs, diag) + (list(extra[i]) if extra is not None else [])
        for k, cls in enumerate(HANDS):
            terms += _own_terms(cls, cur[k])
            terms += _neighbour_terms(cls, cur[k], [n[k] for n in nbs], diag)
        terms.sort(key=lambda t: -t[0])
        out.append(Suspicion(round(sum(t for t, _ in terms), 3), tuple(r for _, r in terms)))
    return out


def smooth_step(a: tuple[HandStats, HandStats], b: tuple[HandStats, HandStats], shape: tuple[int, int],
                area_tol: float = 0.15, move_tol: float = 0.02) -> bool:
    """Whether the masks change smoothly from frame ``a`` to the next frame ``b``: each hand is
    present in both or in neither, its area changes by at most ``area_tol`` (relative) and its
    centroid by at most ``move_tol`` of the diagonal. A stable run is made of such steps."""
    diag = float(np.hypot(*shape))
    for k in (0, 1):
        x, y = a[k], b[k]
        if x.present != y.present:
            return False
        if not x.present:
            continue
        if abs(y.area - x.area) > area_tol * max(x.area, 1):
            return False
        if np.hypot(y.cx - x.cx, y.cy - x.cy) > move_tol * diag:
            return False
    return True


__all__ = ["HandStats", "Suspicion", "frame_stats", "hand_stats", "score_frames", "smooth_step"]
