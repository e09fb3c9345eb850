"""Operations on masks and label maps, shared by the §3.2 labelling (:mod:`glovelabel.label`),
the colour proposal (:mod:`glovelabel.colour`) and the reviewer's edits.

A *mask* is an HxW array on one pixel grid (the colour image's, which the depth is registered
to): uint8 with 0 / 255 (a "u8 mask", what OpenCV's calls take and give) or bool. A *label
map* is HxW uint8 with :data:`BACKGROUND` 0, :data:`LEFT` 1, :data:`RIGHT` 2 (DESIGN §2,
docs/formats/seg-shard.md). Points are (x column, y row); sizes, radii and distances are in
pixels of the mask's own grid. Connected means 8-connected unless a function says otherwise.
Every function returns a new array (never writes into its input) unless it says otherwise.
"""

from __future__ import annotations

from typing import Iterator, NamedTuple, Sequence

import cv2
import numpy as np

from glovelabel.camera import CV_SCALAR_SHAPES

BACKGROUND, LEFT, RIGHT = 0, 1, 2
HANDS = (LEFT, RIGHT)

#: (x, y, w, h): a box in pixels (x column, y row of its top-left pixel)
Box = tuple[int, int, int, int]
#: a connected blob: its bounding box and its u8 mask inside that box (h x w, 0 or 255)
Blob = tuple[Box, np.ndarray]

_NP_CMP = {cv2.CMP_EQ: np.equal, cv2.CMP_GE: np.greater_equal}
_SWAP_LUT = np.arange(256, dtype=np.uint8)
_SWAP_LUT[LEFT], _SWAP_LUT[RIGHT] = RIGHT, LEFT


def _compare(a: np.ndarray, value: float, op: int) -> np.ndarray:
    """``cv2.compare(a, value, op)`` (u8 mask), also right for the 1x1 and 4x1 arrays that
    OpenCV's binding would read as a Scalar (:data:`glovelabel.camera.CV_SCALAR_SHAPES`)."""
    if a.shape in CV_SCALAR_SHAPES:
        return _NP_CMP[op](a, value).astype(np.uint8) * np.uint8(255)
    return cv2.compare(a, value, op)


def _as_u8(mask: np.ndarray) -> np.ndarray:
    """A bool or 0/nonzero uint8 mask as 0/1 uint8 (a view for bool: no copy)."""
    return mask.view(np.uint8) if mask.dtype == bool else mask


# --- filters -------------------------------------------------------------------------------

def median_blur(mask: np.ndarray, ksize: int) -> np.ndarray:
    """The ``ksize`` x ``ksize`` median of a u8 mask, border replicated: exactly
    ``cv2.medianBlur(mask, ksize)``. ``ksize`` is odd, in pixels; 1 returns ``mask`` itself.

    Why a second route: the blur runs per frame and glove in ingest's hot path. The median of
    k*k values that are all 0 or 255 is 255 exactly when more than half of them are, so it is
    a box count compared with k*k/2, several times faster than the general median. That
    count is used while it fits uint16 (ksize <= 15), cv2.medianBlur beyond. Both routes give
    the same mask (tests/glovelabel/test_masks.py checks them against cv2.medianBlur).
    """
    if ksize <= 1:
        return mask
    k2 = ksize * ksize
    if k2 * 255 > 65535:
        return cv2.medianBlur(mask, ksize)
    count = cv2.boxFilter(mask, cv2.CV_16U, (ksize, ksize), normalize=False, borderType=cv2.BORDER_REPLICATE)
    return _compare(count, (k2 // 2 + 1) * 255, cv2.CMP_GE)


def nonzero_window(mask: np.ndarray, pad: int, origin: tuple[int, int] = (0, 0),
                   frame_shape: tuple[int, int] | None = None
                   ) -> tuple[np.ndarray, tuple[int, int, int, int]] | None:
    """The box around ``mask``'s nonzero pixels grown by ``pad`` pixels and clipped to the
    frame, with the mask's values in it: ``(window, (x0, y0, x1, y1))`` in frame pixels (x1,
    y1 exclusive), or None when the mask is all zero.

    ``mask`` covers the box of the frame (``frame_shape`` H, W; default the mask itself) whose
    top-left pixel is ``origin`` (x, y); where the window reaches past it, it is zero.
    Why: a filter of radius ``pad`` (the median blur: ksize // 2) of a mask that is zero
    outside the window is zero outside it too, so filtering the window alone gives the
    full-frame result (a glove covers a few % of the frame). A view of ``mask`` when the
    window lies inside it, a copy otherwise.
    """
    bx, by, bw, bh = cv2.boundingRect(mask)
    if not bw:
        return None
    ox, oy = origin
    H, W = frame_shape if frame_shape is not None else mask.shape
    bx, by = bx + ox, by + oy
    x0, y0, x1, y1 = max(0, bx - pad), max(0, by - pad), min(W, bx + bw + pad), min(H, by + bh + pad)
    mh, mw = mask.shape
    if x0 >= ox and y0 >= oy and x1 <= ox + mw and y1 <= oy + mh:
        return mask[y0 - oy:y1 - oy, x0 - ox:x1 - ox], (x0, y0, x1, y1)
    win = np.zeros((y1 - y0, x1 - x0), mask.dtype)
    win[by - y0:by - y0 + bh, bx - x0:bx - x0 + bw] = mask[by - oy:by - oy + bh, bx - ox:bx - ox + bw]
    return win, (x0, y0, x1, y1)


def grow(mask: np.ndarray, px: int) -> np.ndarray:
    """HxW bool: ``mask`` (bool or u8) grown by ``px`` pixels: every pixel within ``px`` of it
    in both x and y (a (2px+1)-square structuring element). ``px`` < 0 shrinks (:func:`shrink`
    by -px); 0 returns the mask as bool (a bool mask itself)."""
    if px < 0:
        return shrink(mask, -px)
    if px == 0:
        return mask if mask.dtype == bool else mask > 0
    return cv2.dilate(_as_u8(mask), np.ones((2 * px + 1,) * 2, np.uint8)) > 0


def shrink(mask: np.ndarray, px: int) -> np.ndarray:
    """HxW bool: ``mask`` shrunk by ``px`` pixels (the pixels whose (2px+1)-square neighbourhood
    lies in the mask). The frame's edge does not eat into it (OpenCV's erosion border), so a
    hand cut by the edge keeps its edge pixels. ``px`` < 0 grows; 0 returns it as bool."""
    if px < 0:
        return grow(mask, -px)
    if px == 0:
        return mask if mask.dtype == bool else mask > 0
    return cv2.erode(_as_u8(mask), np.ones((2 * px + 1,) * 2, np.uint8)) > 0


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """HxW bool: ``mask`` (bool or u8) with its holes filled: the background pixels that no
    4-connected path of background pixels joins to the frame's border."""
    m = _as_u8(mask) > 0
    h, w = m.shape
    outside = np.full((h + 2, w + 2), 255, np.uint8)  # a 1-pixel ring joins all of the border
    outside[1:-1, 1:-1][m] = 0
    cv2.floodFill(outside, None, (0, 0), 0, flags=4)
    return m | (outside[1:-1, 1:-1] > 0)


# --- connected components ------------------------------------------------------------------

class Component(NamedTuple):
    """One connected component: ``area`` in pixels, bounding ``box``, ``centroid`` (x, y,
    float pixels) and ``mask``, HxW bool inside the box (h x w)."""

    area: int
    box: Box
    centroid: tuple[float, float]
    mask: np.ndarray


def components(mask: np.ndarray, min_area: float = 0) -> Iterator[Component]:
    """The 8-connected components of a u8 mask with at least ``min_area`` pixels, largest
    first (ties in OpenCV's label order not guaranteed). Lazy: a component's mask is cut out
    only when it is reached, so a caller that stops at the first fit pays for one."""
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    for i in 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA]):
        area = int(stats[i, cv2.CC_STAT_AREA])
        if area < min_area:
            return
        x, y, w, h = (int(v) for v in stats[i, :4])
        yield Component(area, (x, y, w, h), (float(cents[i][0]), float(cents[i][1])), lab[y:y + h, x:x + w] == i)


def largest_component(mask: np.ndarray, min_area: int = 0, prefer: np.ndarray | None = None) -> Blob | None:
    """The largest 8-connected component of a u8 mask as a :data:`Blob`, or None when there is
    none or it has fewer than ``min_area`` pixels.

    ``prefer`` (HxW bool, same grid): when two or more components exist and some overlap it,
    the one overlapping it most wins instead (temporal consistency: a larger same-coloured
    distractor must not take the label from the hand tracked in the previous frame).
    """
    return chosen_component(mask, min_area, prefer)[0]


def chosen_component(mask: np.ndarray, min_area: int = 0,
                     prefer: np.ndarray | None = None) -> tuple[Blob | None, int]:
    """(:func:`largest_component`'s blob, the pixels of the largest *other* component): the
    second says how close a rival blob of the same colour came (0 when there is none)."""
    h, w = mask.shape
    # 16-bit labels are cheaper to write; a mask has at most ceil(h/2)*ceil(w/2) 8-connected blobs
    ltype = cv2.CV_16U if ((h + 1) // 2) * ((w + 1) // 2) < 65535 else cv2.CV_32S
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=ltype)
    if n <= 1:
        return None, 0
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = 1 + int(np.argmax(areas))
    if prefer is not None and n > 2:
        ov = np.bincount(lab[prefer], minlength=n)[1:]  # overlap counts: one bincount, no loop
        if ov.max() > 0:
            best = 1 + int(np.argmax(ov))
    x, y, w, h, area = stats[best].tolist()
    rival = int(np.delete(areas, best - 1).max()) if n > 2 else 0
    if area < min_area:
        return None, rival
    # cv2 calls from here on (they release the GIL, numpy's boolean indexing does not), so
    # ingest's labelling threads run side by side
    return ((x, y, w, h), _compare(lab[y:y + h, x:x + w], best, cv2.CMP_EQ)), rival


# --- label maps ----------------------------------------------------------------------------

def class_counts(labels: np.ndarray, n_classes: int = 3) -> np.ndarray:
    """Pixels per label value 0 .. n_classes-1 (int64, length ``n_classes``); ValueError when a
    label is ``n_classes`` or more."""
    counts = np.bincount(labels.ravel(), minlength=n_classes)
    if len(counts) > n_classes:
        raise ValueError(f"label map holds value {len(counts) - 1}, outside 0..{n_classes - 1}")
    return counts


def swap_left_right(labels: np.ndarray) -> np.ndarray:
    """The label map with :data:`LEFT` and :data:`RIGHT` exchanged (other values kept)."""
    return _SWAP_LUT[labels]


def keep_largest_per_class(labels: np.ndarray) -> np.ndarray:
    """The label map with only the largest 8-connected blob of each hand; the rest is background."""
    out = np.zeros_like(labels)
    for cls in HANDS:
        blob = largest_component(_compare(labels, cls, cv2.CMP_EQ))
        if blob is not None:
            (x, y, w, h), m = blob
            out[y:y + h, x:x + w][m > 0] = cls
    return out


def flood_fill(labels: np.ndarray, x: int, y: int, value: int, connectivity: int = 4) -> np.ndarray:
    """The label map with the region of pixel (``x``, ``y``) set to ``value``: the pixels of
    that pixel's label joined to it (``connectivity`` 4 or 8). The reviewer's bucket fill: 4
    keeps a fill of the background inside a hand from leaking through a diagonal gap."""
    h, w = labels.shape
    if not (0 <= x < w and 0 <= y < h):
        raise ValueError(f"seed pixel ({x}, {y}) is outside the {w}x{h} label map")
    out = labels.copy()
    cv2.floodFill(out, None, (int(x), int(y)), int(value), flags=connectivity)
    return out


def delete_blob(labels: np.ndarray, x: int, y: int) -> np.ndarray:
    """The label map with the 8-connected blob under pixel (``x``, ``y``) set to background
    (unchanged when that pixel is background)."""
    return flood_fill(labels, x, y, BACKGROUND, connectivity=8)


def grow_class(labels: np.ndarray, cls: int, px: int) -> np.ndarray:
    """The label map with class ``cls`` grown by ``px`` pixels (see :func:`grow`) into the
    background only: growing one hand never takes pixels from the other."""
    grown = grow(_compare(labels, cls, cv2.CMP_EQ), px) & (labels == BACKGROUND)
    out = labels.copy()
    out[grown] = cls
    return out


def shrink_class(labels: np.ndarray, cls: int, px: int) -> np.ndarray:
    """The label map with class ``cls`` shrunk by ``px`` pixels (see :func:`shrink`); the
    pixels it loses become background."""
    this = labels == cls
    out = labels.copy()
    out[this & ~shrink(this, px)] = BACKGROUND
    return out


def brush(labels: np.ndarray, points: Sequence[tuple[int, int]], radius_px: int, value: int) -> np.ndarray:
    """The label map with a stroke painted in ``value``: a disc of ``radius_px`` pixels at each
    point (x, y) and a band as wide joining consecutive points."""
    out = labels.copy()
    pts = [(int(x), int(y)) for x, y in points]
    for a, b in zip(pts, pts[1:], strict=False):
        cv2.line(out, a, b, int(value), thickness=2 * radius_px + 1)
    for p in pts:
        cv2.circle(out, p, radius_px, int(value), thickness=-1)
    return out


# --- the reviewer's edits ------------------------------------------------------------------

def stroke_mask(shape: tuple[int, int], points: Sequence[tuple[int, int]], radius_px: int) -> np.ndarray:
    """HxW bool: the pixels a stroke through ``points`` (x, y) covers: a disc of ``radius_px``
    pixels at each point and a band as wide joining consecutive points, so a fast mouse drag
    whose positions lie far apart leaves no gaps. Empty ``points``: all False."""
    m = np.zeros(shape, np.uint8)
    pts = [(int(x), int(y)) for x, y in points]
    r = max(0, int(radius_px))
    for a, b in zip(pts, pts[1:], strict=False):
        cv2.line(m, a, b, 1, thickness=2 * r + 1)
    for p in pts:
        cv2.circle(m, p, r, 1, thickness=-1)
    return m.view(bool)


def paint_mask(labels: np.ndarray, mask: np.ndarray, value: int, keep: Sequence[int] = ()) -> np.ndarray:
    """The label map with the pixels of ``mask`` (HxW bool) set to ``value``, except pixels whose
    label is in ``keep`` (the reviewer's brush keeps the other hand: ``keep=(RIGHT,)`` when
    painting LEFT)."""
    sel = mask.astype(bool, copy=False)
    for k in keep:
        if k != value:
            sel = sel & (labels != k)
    out = labels.copy()
    out[sel] = value
    return out


def brush_stroke(labels: np.ndarray, points: Sequence[tuple[int, int]], radius_px: int, value: int,
                 overwrite_other_hand: bool = False) -> np.ndarray:
    """:func:`brush`, but by default a hand's brush never overwrites the other hand's pixels
    (painting LEFT over RIGHT keeps RIGHT); a background brush erases every class."""
    keep = () if overwrite_other_hand or value == BACKGROUND else tuple(h for h in HANDS if h != value)
    return paint_mask(labels, stroke_mask(labels.shape, points, radius_px), value, keep)


def erase_stroke(labels: np.ndarray, points: Sequence[tuple[int, int]], radius_px: int,
                 cls: int | None = None) -> np.ndarray:
    """The label map with the stroke's pixels of class ``cls`` set to background (every class
    when ``cls`` is None or :data:`BACKGROUND`): the eraser of one hand leaves the other alone."""
    sel = stroke_mask(labels.shape, points, radius_px)
    if cls not in (None, BACKGROUND):
        sel &= labels == cls
    out = labels.copy()
    out[sel] = BACKGROUND
    return out


def count_holes(mask: np.ndarray, min_area: int = 1) -> int:
    """How many holes (background regions enclosed by the mask, 4-connected to each other, of
    at least ``min_area`` pixels) a bool or u8 mask has."""
    m = _as_u8(mask) > 0
    holes = (fill_holes(m) & ~m).view(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(holes, connectivity=4)
    return int(np.count_nonzero(stats[1:, cv2.CC_STAT_AREA] >= min_area))


def carry_edit(before: np.ndarray, after: np.ndarray, target: np.ndarray, depth_src: np.ndarray | None = None,
               depth_dst: np.ndarray | None = None, tol_m: float = 0.03) -> np.ndarray:
    """The label map ``target`` with the edit that turned ``before`` into ``after`` (label maps of
    one frame) applied to it: each pixel the edit changed gets the edit's new value in ``target``
    too. With depth (HxW float32 metres, NaN invalid) of the edited frame (``depth_src``) and
    of the target (``depth_dst``), only where both are valid and within ``tol_m`` metres of each
    other: an edit of a hand does not spill onto the table behind it once the hand has moved.
    A pixel the edit cleared (hand -> background) is cleared only where the target still has
    that hand there."""
    changed = before != after
    if depth_src is not None and depth_dst is not None:
        with np.errstate(invalid="ignore"):
            changed &= np.abs(depth_src - depth_dst) <= tol_m
    out = target.copy()
    added = changed & (after != BACKGROUND)
    out[added] = after[added]
    cleared = changed & (after == BACKGROUND) & (target == before)
    out[cleared] = BACKGROUND
    return out
