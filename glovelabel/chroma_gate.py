"""The chroma gate: where in an I420 frame can a glove's HSV range pass at all?

Why it exists: the §3.2 threshold converts every pixel to HSV and tests it, though the gloves
cover a few % of the frame. An I420 frame gives each 2x2 block one chroma pair (U, V); a
table over the 65536 pairs says, per range, whether *some* luma Y makes a pixel of that
chroma pass. Pixels whose block's bit is clear fail the range whatever their Y, so the HSV
test runs only in the box of the candidate blocks, and the labels are identical to the
full-frame test (tests/glovelabel/test_label.py checks the table against all 2^24 (Y, U, V)
triples and the gated labels against the full-frame ones). docs/adr/0003-auto-labelling.md
has the measurements.

The frames are BT.601 video range, converted exactly as OpenCV's I420 -> RGB -> HSV does.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Sequence

import cv2
import numpy as np

from glovelabel.camera import i420_planes
from glovelabel.colour import HSVRange

#: The table's build lays out every (Y, U, V) triple once: each of the 65536 (U, V) pairs
#: fills 64 chroma samples of a row (2x2 pixels each, so 256 Y values), 32 pairs per row;
#: tiles of 64 chroma rows (2048 pairs, 128x4096 pixels) stay in cache.
_TILE_ROWS, _PAIRS_PER_ROW, _REPEAT = 64, 32, 64
_TILE_W = 2 * _PAIRS_PER_ROW * _REPEAT  # 4096 pixels

#: When a glove's candidate blocks fill less than _SPARSE of their box (clutter in the
#: glove's colours, spread over the frame) and the box is at least two bands high, the HSV
#: test runs per band of _BAND block rows, each in its own box: far fewer pixels tested, the
#: same labels. A dense box (the glove alone) stays whole: bands would only add calls.
_BAND, _SPARSE = 32, 0.25

#: hsv_box(x, y, w, h) -> one range's u8 mask of that box of the frame (frame pixels, all even)
HSVBoxTest = Callable[[int, int, int, int], np.ndarray]


def _y_tile() -> np.ndarray:
    """The Y plane shared by all tiles: pixel (2r+dy, 2c+dx) holds 4*(c % 64) + 2*dy + dx."""
    c = np.arange(_TILE_W) // 2
    row0 = (4 * (c % _REPEAT) + np.arange(_TILE_W) % 2).astype(np.uint8)
    y = np.empty((2 * _TILE_ROWS, _TILE_W), np.uint8)
    y[0::2], y[1::2] = row0, row0 + 2
    return y


def build_table(ranges: Sequence[HSVRange], threads: int = 2) -> np.ndarray:
    """The gate: a 65536-entry uint8 table over the chroma pair ``U * 256 + V``; bit i is set
    when some luma Y gives a pixel that ``ranges[i]`` accepts (at most 8 ranges). Every one of
    the 2^24 triples is converted, split over ``threads``."""
    if len(ranges) > 8:
        raise ValueError("at most 8 ranges fit in a uint8 gate")
    y = _y_tile()
    rows_per_tile = _TILE_ROWS * _PAIRS_PER_ROW
    out = np.zeros(65536, np.uint8)

    def tiles(ts: range) -> None:  # each call fills its own slice of `out`
        for t in ts:
            k = np.arange(t * rows_per_tile, (t + 1) * rows_per_tile, dtype=np.int32).reshape(_TILE_ROWS, -1)
            u = np.repeat((k >> 8).astype(np.uint8), _REPEAT, axis=1)
            v = np.repeat((k & 255).astype(np.uint8), _REPEAT, axis=1)
            i420 = np.concatenate([y.reshape(-1), u.reshape(-1), v.reshape(-1)]).reshape(-1, _TILE_W)
            hsv = cv2.cvtColor(cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420), cv2.COLOR_RGB2HSV)
            for i, r in enumerate(ranges):
                m = r.mask_u8(hsv)
                m = cv2.bitwise_or(m[0::2], m[1::2])  # the two pixel rows of each chroma row
                # any of a pair's 128 pixels, 8 at a time (cv2.reduce along rows is far slower)
                hit = m.view(np.uint64).reshape(-1, 2 * _REPEAT // 8).any(axis=1)
                out[t * rows_per_tile:(t + 1) * rows_per_tile][hit] |= np.uint8(1 << i)

    n, threads = 65536 // rows_per_tile, max(1, threads)
    parts = [range(n * j // threads, n * (j + 1) // threads) for j in range(threads)]
    if len(parts) == 1:
        tiles(parts[0])
    else:
        # the conversions release the GIL: the labelling thread that needs the table first
        # builds it on both cores instead of leaving one idle while the other waits
        with ThreadPoolExecutor(len(parts), thread_name_prefix="chroma-gate") as pool:
            list(pool.map(tiles, parts))
    return out


def chroma_pairs(i420) -> np.ndarray:
    """``U * 256 + V`` (uint16, H/2 x W/2) of an I420 frame (one (3H/2) x W uint8 array, or
    :class:`glovelabel.camera.I420Planes`)."""
    _, u, v = i420_planes(i420)
    idx = u.astype(np.uint16)
    idx <<= 8
    idx |= v
    return idx


def gated_mask(cand: np.ndarray, bit: int, hsv_box: HSVBoxTest) -> tuple[np.ndarray, tuple[int, int]] | None:
    """Range ``bit``'s u8 mask where it can be nonzero, or None when no block is a candidate.

    ``cand`` is the table looked up per 2x2 block (``table.take(chroma_pairs(i420))``, H/2 x
    W/2). Returns ``(mask, (x, y))``: the mask of the frame box at (x, y) (frame pixels)
    holding every candidate block, zero outside the tested boxes, equal to the full-frame
    mask there and, since nothing else can pass, everywhere.
    """
    c = cand & np.uint8(1 << bit)
    cx, cy, cw, ch = cv2.boundingRect(c)
    if not cw:
        return None
    if ch >= 2 * _BAND and cv2.countNonZero(c[cy:cy + ch, cx:cx + cw]) < _SPARSE * cw * ch:
        return _banded_mask(c, (cx, cy, cw, ch), hsv_box), (2 * cx, 2 * cy)
    return hsv_box(2 * cx, 2 * cy, 2 * cw, 2 * ch), (2 * cx, 2 * cy)


def _banded_mask(c: np.ndarray, box: tuple[int, int, int, int], hsv_box: HSVBoxTest) -> np.ndarray:
    """The mask of the candidates ``c`` (blocks) in ``box`` (blocks), tested band by band, each
    band in the box of its own candidates; the pixels between have no chance to pass."""
    cx, cy, cw, ch = box
    mx, my = 2 * cx, 2 * cy
    m = np.zeros((2 * ch, 2 * cw), np.uint8)
    for y0 in range(cy, cy + ch, _BAND):
        bx, by, bw, bh = cv2.boundingRect(c[y0:min(y0 + _BAND, cy + ch), cx:cx + cw])
        if bw:
            px, py = 2 * (cx + bx), 2 * (y0 + by)
            m[py - my:py - my + 2 * bh, px - mx:px - mx + 2 * bw] = hsv_box(px, py, 2 * bw, 2 * bh)
    return m
