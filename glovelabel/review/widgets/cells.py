"""A canvas of pixels as lines of half-block cells: each cell is "▀" with the top pixel as its
foreground colour and the bottom pixel as its background (truecolor), so a cell shows two
pixels and the picture works in any truecolor terminal, tmux included."""

from __future__ import annotations

import numpy as np
from rich.color import Color, ColorTriplet, ColorType
from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip

HALF = "\u2580"
_COLOURS: dict[int, Color] = {}
_STYLES: dict[int, Style] = {}
_CACHE_MAX = 300_000  # entries: a few tens of MB at most, then the caches start again
#: colours are rounded to 6 bits per channel (64 levels; the picture has 2 pixels per cell, the
#: rounding is not what limits it): cells then repeat within and across frames, so their Rich
#: styles (and the escape codes Textual makes from them) are built once, not per frame;
#: docs/review.md has the measurement
QUANT_MASK = np.uint8(0xFC)


def _colour(v: int) -> Color:
    c = _COLOURS.get(v)
    if c is None:
        c = _COLOURS[v] = Color(f"#{v:06x}", ColorType.TRUECOLOR, triplet=ColorTriplet(v >> 16, (v >> 8) & 255, v & 255))
    return c


def _style(key: int) -> Style:
    # Style.from_color skips Style()'s argument parsing: ~4x cheaper per new pair of colours
    st = _STYLES[key] = Style.from_color(_colour(key >> 24), _colour(key & 0xFFFFFF))
    return st


def canvas_strips(canvas: np.ndarray) -> list[Strip]:
    """An (2R) x C x 3 uint8 RGB canvas as R strips of C cells. Runs of equal cells become one
    segment (a labels-only view or black margins cost one segment per run)."""
    if len(_STYLES) > _CACHE_MAX or len(_COLOURS) > _CACHE_MAX:
        _STYLES.clear()
        _COLOURS.clear()
    h = canvas.shape[0] // 2 * 2
    rgb = (canvas[:h] & QUANT_MASK).astype(np.uint32)
    packed = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    keys = (packed[0::2].astype(np.uint64) << np.uint64(24)) | packed[1::2].astype(np.uint64)
    width = keys.shape[1]
    get = _STYLES.get
    strips = []
    for row in keys:
        change = np.flatnonzero(row[1:] != row[:-1]) + 1
        starts = [0, *change.tolist()]
        lengths = np.diff(starts + [width]).tolist()
        segs = [Segment(HALF * n, get(v) or _style(v)) for n, v in zip(lengths, row[starts].tolist(), strict=True)]
        strips.append(Strip(segs, width))
    return strips
