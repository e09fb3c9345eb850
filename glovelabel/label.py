"""§3.2 auto-labelling of one RGBD frame, plus optional refinements measured by
``tools/bench/bench_ingest_f1.py``.

Labels (DESIGN §2): 0 background, 1 left hand, 2 right hand. Colour images are uint8 HxWx3
RGB; depth is float32 HxW metres (NaN invalid) on the same pixel grid.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, fields

import cv2
import numpy as np

from glovelabel.camera import (
    CV_SCALAR_SHAPES,
    DEPTH_MAX_M,
    DEPTH_MIN_M,
    depth_from_uint16,
    i420_box_rgb,
    i420_planes,
    i420_to_rgb,
)
from glovelabel.colour import ColourModel, HSVRange
from glovelabel.errors import ConfigError

BACKGROUND, LEFT, RIGHT = 0, 1, 2
REFINE_CHOICES = ("none", "depth", "grabcut")


@dataclass(frozen=True)
class LabelParams:
    """Every labelling parameter. Defaults: §3.2, plus the refinements the F1 bench shows help.

    The thesis does not state the median kernel; 5 px (at 640x480) is the common choice.
    ``refine="depth"`` is on by default: on the synthetic benchmark (docs/ingest.md) it
    raised the weaker hand's F1 by up to 0.07 and cost at most 0.027 (one hard scene). ``adapt``
    helps a little on most recordings but, when the largest blob of a frame is same-coloured
    clutter, it adapts to the clutter and locks on (F1 0.90 -> 0.01 on one hard scene), so
    it is off; so is ``temporal``, which locks on the same way.
    ``refine="none", adapt=False`` is exactly §3.2.
    """

    median_ksize: int = 5  #: median blur kernel (odd, pixels); 1 disables the blur
    depth_min_m: float = DEPTH_MIN_M  #: R_D lower bound, metres
    depth_max_m: float = DEPTH_MAX_M  #: R_D upper bound, metres
    refine: str = "depth"  #: "none", "depth" (drop pixels far from the blob's depth) or "grabcut"
    depth_tol_m: float = 0.10  #: "depth" refinement: max |d - blob median depth|, metres
    temporal: bool = False  #: keep the component overlapping the previous frame's mask
    adapt: bool = False  #: re-estimate S/V bounds from each frame's mask for the next frame
    adapt_rate: float = 0.3  #: adaptation step (0 = frozen, 1 = replace), per frame
    min_area_px: int = 0  #: a blob smaller than this (pixels) is dropped (0 keeps any)

    def __post_init__(self) -> None:
        if self.median_ksize < 1 or self.median_ksize % 2 == 0:
            raise ConfigError(f"--median must be an odd number of pixels >= 1, got {self.median_ksize}")
        if not 0 <= self.depth_min_m < self.depth_max_m:
            raise ConfigError(f"depth range must satisfy 0 <= min < max, got [{self.depth_min_m}, {self.depth_max_m}] m")
        if self.refine not in REFINE_CHOICES:
            raise ConfigError(f"--refine must be one of {', '.join(REFINE_CHOICES)}, got {self.refine!r}")
        if self.depth_tol_m <= 0:
            raise ConfigError(f"--depth-tol must be positive (metres), got {self.depth_tol_m}")
        if not 0 <= self.adapt_rate <= 1:
            raise ConfigError(f"--adapt-rate must be in [0, 1], got {self.adapt_rate}")
        if self.min_area_px < 0:
            raise ConfigError(f"--min-area must be >= 0 pixels, got {self.min_area_px}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "LabelParams":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


#: (x, y, w, h) bounding box in pixels and the blob's mask inside it (uint8, 0 or 255)
Blob = tuple[tuple[int, int, int, int], np.ndarray]
_OVERLAP_LUT = np.array([0, 1, 2, 0] + [0] * 252, np.uint8)  # 1+2 = 3 (both gloves) -> background
#: --refine depth: the blob's median depth comes from a histogram of 1 mm bins over 0-16.384 m
#: (a cv2 call that releases the GIL, unlike np.median; 1 mm against a 10 cm tolerance)
_SNAP_BINS, _SNAP_MAX_M = 16384, 16.384
_SNAP_BLOCKS = 128


_NP_CMP = {cv2.CMP_EQ: np.equal, cv2.CMP_GE: np.greater_equal}


def _compare(a: np.ndarray, value: float, op: int) -> np.ndarray:
    """``cv2.compare(a, value, op)`` (0/255 uint8) that is also right for 1x1 and 4x1 arrays."""
    if a.shape in CV_SCALAR_SHAPES:
        return _NP_CMP[op](a, value).astype(np.uint8) * np.uint8(255)
    return cv2.compare(a, value, op)


def median_blur_mask(mask: np.ndarray, ksize: int) -> np.ndarray:
    """``cv2.medianBlur(mask, ksize)`` of a 0/255 uint8 mask, computed as a box count: the median
    of k*k binary values is 255 exactly when more than half of them are. Same output (both
    replicate the border), ~6x faster on a glove's box (ksize odd; 1 returns ``mask``)."""
    if ksize <= 1:
        return mask
    k2 = ksize * ksize
    if k2 * 255 > 65535:  # the sum of 255s must fit in uint16 (ksize <= 15)
        return cv2.medianBlur(mask, ksize)
    count = cv2.boxFilter(mask, cv2.CV_16U, (ksize, ksize), normalize=False, borderType=cv2.BORDER_REPLICATE)
    return _compare(count, (k2 // 2 + 1) * 255, cv2.CMP_GE)


#: The chroma gate's build lays out every (Y, U, V) triple once: each of the 65536 (U, V)
#: pairs fills 64 chroma samples of a row (2x2 pixels each, so 256 Y values), 32 pairs per
#: row; tiles of 64 chroma rows (2048 pairs, 128x4096 pixels) stay in cache.
_GATE_TILE_ROWS, _GATE_PAIRS_PER_ROW, _GATE_REPEAT = 64, 32, 64
_GATE_W = 2 * _GATE_PAIRS_PER_ROW * _GATE_REPEAT  # 4096 pixels


#: Gated labelling: when a glove's candidate 2x2 blocks fill less than _GATE_SPARSE of their
#: box and the box is at least two bands high, the HSV test runs per band of _GATE_BAND block
#: rows, in each band's own box, with the same labels. On the hard scene the left glove's box
#: covered ~70 % of the frame and its candidates 7 % of the box: bands test ~5x fewer pixels,
#: labelling 1.40 -> 1.23 ms. The easy scene's boxes (~43 % filled) stay whole: there bands
#: saved little and cost calls.
_GATE_BAND, _GATE_SPARSE = 32, 0.25


def _gate_y_tile() -> np.ndarray:
    """The Y plane shared by all tiles: pixel (2r+dy, 2c+dx) holds 4*(c % 64) + 2*dy + dx."""
    c = np.arange(_GATE_W) // 2
    row0 = (4 * (c % _GATE_REPEAT) + np.arange(_GATE_W) % 2).astype(np.uint8)
    y = np.empty((2 * _GATE_TILE_ROWS, _GATE_W), np.uint8)
    y[0::2], y[1::2] = row0, row0 + 2
    return y


def chroma_gate(ranges: tuple[HSVRange, ...], threads: int = 2) -> np.ndarray:
    """A 65536-entry table over the chroma pair ``U * 256 + V`` of a BT.601 video-range I420
    frame: bit i is set when some luma Y gives a pixel that ``ranges[i]`` accepts, through
    exactly OpenCV's I420 -> RGB -> HSV conversions (every one of the 2^24 triples is tried,
    ~45 ms of CPU, split over ``threads``). A pixel whose 2x2 block's chroma has bit i clear is
    outside mask i, so the HSV test only needs the box of the pixels whose bit is set (at most
    8 ranges)."""
    if len(ranges) > 8:
        raise ValueError("at most 8 ranges fit in a uint8 gate")
    y = _gate_y_tile()
    rows_per_tile = _GATE_TILE_ROWS * _GATE_PAIRS_PER_ROW
    out = np.zeros(65536, np.uint8)

    def tiles(ts: range) -> None:  # each call fills its own slice of `out`
        for t in ts:
            k = np.arange(t * rows_per_tile, (t + 1) * rows_per_tile, dtype=np.int32).reshape(_GATE_TILE_ROWS, -1)
            u = np.repeat((k >> 8).astype(np.uint8), _GATE_REPEAT, axis=1)
            v = np.repeat((k & 255).astype(np.uint8), _GATE_REPEAT, axis=1)
            i420 = np.concatenate([y.reshape(-1), u.reshape(-1), v.reshape(-1)]).reshape(-1, _GATE_W)
            hsv = cv2.cvtColor(cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420), cv2.COLOR_RGB2HSV)
            for i, r in enumerate(ranges):
                m = r.mask_u8(hsv)
                m = cv2.bitwise_or(m[0::2], m[1::2])  # the two pixel rows of each chroma row
                # any of a pair's 128 pixels, 8 at a time (cv2.reduce along rows is 20x slower)
                hit = m.view(np.uint64).reshape(-1, 2 * _GATE_REPEAT // 8).any(axis=1)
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


def _pick_component(mask_u8: np.ndarray, prev: np.ndarray | None, min_area: int) -> Blob | None:
    """The largest 8-connected component (or the one overlapping ``prev`` most) as a :data:`Blob`."""
    h, w = mask_u8.shape
    # 16-bit labels are cheaper to write; a box has at most ceil(h/2)*ceil(w/2) 8-connected blobs
    ltype = cv2.CV_16U if ((h + 1) // 2) * ((w + 1) // 2) < 65535 else cv2.CV_32S
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask_u8, connectivity=8, ltype=ltype)
    if n <= 1:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if prev is not None and n > 2:
        # temporal consistency: a larger distractor blob must not steal the label from the
        # hand tracked in the previous frame; overlap counts are one bincount, no Python loop
        ov = np.bincount(lab[prev], minlength=n)[1:]
        if ov.max() > 0:
            best = 1 + int(np.argmax(ov))
    x, y, w, h, area = stats[best].tolist()
    if area < min_area:
        return None
    # everything after this works inside the blob's bounding box: a glove covers a few % of
    # the frame. The per-pixel work is in cv2 calls, which release the GIL, so ingest's
    # labelling threads run side by side (numpy's boolean indexing and median hold it).
    return (x, y, w, h), _compare(lab[y:y + h, x:x + w], best, cv2.CMP_EQ)


def _depth_snap(blob: Blob, depth: np.ndarray, tol_m: float, origin: tuple[int, int] = (0, 0)) -> Blob:
    """Drop blob pixels whose depth (metres) is more than ``tol_m`` from the median depth of
    the blob's valid pixels (to 1 mm; depths beyond 16 m do not count). ``depth`` is a window
    of the frame whose top-left pixel is ``origin`` (x, y)."""
    (x, y, w, h), m = blob
    ox, oy = origin
    d = depth[y - oy:y - oy + h, x - ox:x - ox + w]
    if d.dtype != np.float32:
        d = d.astype(np.float32)
    # calcHist would count NaN in its last bin: valid pixels only
    valid = cv2.compare(d, d, cv2.CMP_EQ)
    cv2.bitwise_and(valid, m, dst=valid)
    hist = cv2.calcHist([d], [0], valid, [_SNAP_BINS], [0.0, _SNAP_MAX_M]).reshape(_SNAP_BLOCKS, -1)
    total = float(hist.sum())  # float32 counts are exact integers (< 2**24 pixels)
    if total <= 0:
        return blob
    # the first bin whose running count reaches half: find its block of 128 bins, then the bin
    # (same bin as one cumsum over all 16384, at 40 % of the cost)
    block_cum = np.cumsum(hist.sum(axis=1))
    b = int(np.searchsorted(block_cum, total / 2.0))
    before = block_cum[b - 1] if b else np.float32(0)
    k = b * hist.shape[1] + int(np.searchsorted(before + np.cumsum(hist[b]), total / 2.0))
    med = (k + 0.5) * _SNAP_MAX_M / _SNAP_BINS
    keep = cv2.inRange(d, med - tol_m, med + tol_m)  # NaN fails the test
    return (x, y, w, h), cv2.bitwise_and(m, keep, dst=keep)


def _grabcut_refine(rgb: np.ndarray, blob: Blob, iterations: int = 2) -> Blob:
    """GrabCut (GC_INIT_WITH_MASK) in the blob's padded bounding box, seeded from the blob."""
    (x, y, w, h), m = blob
    if cv2.countNonZero(m) < 30:
        return blob
    H, W = rgb.shape[:2]
    pad = 12
    x0, y0, x1, y1 = max(0, x - pad), max(0, y - pad), min(W, x + w + pad), min(H, y + h + pad)
    c = np.zeros((y1 - y0, x1 - x0), np.uint8)
    c[y - y0:y - y0 + h, x - x0:x - x0 + w] = m // 255
    k = np.ones((5, 5), np.uint8)
    sure = cv2.erode(c, k, iterations=2)
    maybe = cv2.dilate(c, k, iterations=1)
    gc = np.full(c.shape, cv2.GC_BGD, np.uint8)
    gc[maybe > 0] = cv2.GC_PR_BGD
    gc[c > 0] = cv2.GC_PR_FGD
    gc[sure > 0] = cv2.GC_FGD
    if not (gc == cv2.GC_BGD).any() or not (gc == cv2.GC_FGD).any():
        return blob
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(np.ascontiguousarray(rgb[y0:y1, x0:x1, ::-1]), gc, None, bgd, fgd, iterations,
                cv2.GC_INIT_WITH_MASK)
    return (x0, y0, x1 - x0, y1 - y0), ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8) * np.uint8(255)


class Labeller:
    """Labels a sequence of frames; holds the state of the temporal and adaptive options.

    ``label(rgb, depth)`` returns HxW uint8 labels (0/1/2). Feed frames in order; call
    :meth:`reset` at a discontinuity (a new segment after a seek).
    """

    def __init__(self, model: ColourModel, params: LabelParams = LabelParams()):
        self.model = model
        self.params = params
        self._gate: np.ndarray | None = None
        self._gate_lock = threading.Lock()
        self._start_lock = threading.Lock()
        self._gate_started = False
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (temporal state) and the adapted colour ranges."""
        self._prev: dict[int, np.ndarray | None] = {LEFT: None, RIGHT: None}
        self._ranges: dict[int, HSVRange] = {LEFT: self.model.left, RIGHT: self.model.right}
        self._sv: dict[int, np.ndarray] = {k: np.array([r.s_lo, r.s_hi, r.v_lo, r.v_hi], np.float64)
                                           for k, r in self._ranges.items()}

    @property
    def current_ranges(self) -> tuple[HSVRange, HSVRange]:
        """The (left, right) HSV ranges used for the next frame (differ from the model if adapting)."""
        return self._ranges[LEFT], self._ranges[RIGHT]

    def chroma_gate(self) -> np.ndarray:
        """:func:`chroma_gate` of the model's (left, right) ranges, built once (thread-safe;
        waits for a build already running)."""
        with self._gate_lock:
            if self._gate is None:
                self._gate = chroma_gate((self.model.left, self.model.right))
            return self._gate

    def start_chroma_gate(self) -> None:
        """Start building :meth:`chroma_gate` on a background thread, once. :meth:`label` uses
        the table from the frame after it is ready; before, it takes the full-frame path."""
        with self._start_lock:
            if self._gate is None and not self._gate_started:
                self._gate_started = True
                threading.Thread(target=self.chroma_gate, name="chroma-gate-build", daemon=True).start()

    def label(self, rgb: np.ndarray | None, depth: np.ndarray, depth_unit_m: float | None = None, *,
              i420: np.ndarray | None = None) -> np.ndarray:
        """HxW uint8 labels of one frame: RGB uint8 HxWx3, depth float32 HxW metres (NaN invalid),
        or the depth's uint16 integers (0 invalid) with ``depth_unit_m`` metres per step: then
        only the windows around the gloves are converted to metres (the labels are the same).

        ``i420``: the decoder's planes that ``rgb`` is the OpenCV conversion of ((3H/2) x W,
        BT.601 video range). Then the HSV test runs only inside the box of pixels whose chroma
        can pass it (:meth:`chroma_gate`; ~11 % of the frame per glove on the synthetic
        recordings), with the same labels. Ignored with ``adapt`` (its ranges change per frame).
        ``rgb`` may be None when ``i420`` is given: only the tested boxes are converted then.
        """
        p = self.params
        if rgb is None:  # the decoder's planes only (ContainerRecording.color_rgb off)
            if i420 is None or len(i420.shape) != 2 or i420.dtype != np.uint8:
                raise ConfigError("label() needs the RGB colour or the I420 planes")
            if i420.shape[0] * 2 % 3 or i420.shape != (depth.shape[0] * 3 // 2, depth.shape[1]):
                raise ConfigError(f"I420 planes {i420.shape[1]}x{i420.shape[0]} do not fit depth "
                                  f"{depth.shape[1]}x{depth.shape[0]}")
        elif rgb.shape[:2] != depth.shape:
            raise ConfigError(f"colour {rgb.shape[1]}x{rgb.shape[0]} and depth {depth.shape[1]}x{depth.shape[0]} "
                              "are not on the same pixel grid")
        raw = depth_unit_m is not None
        if raw and depth.dtype != np.uint16:
            raise ConfigError(f"depth_unit_m is for uint16 depth, got {depth.dtype}")
        out = np.zeros(depth.shape, np.uint8)
        H, W = depth.shape
        r = p.median_ksize // 2
        # blur and label only the box around each colour mask (+ the blur radius): outside it
        # everything is 0, so the result equals the full-frame one at a fraction of the cost
        gated = (i420 is not None and not p.adapt and H % 2 == 0 and W % 2 == 0
                 and i420.shape == (H * 3 // 2, W) and i420.dtype == np.uint8)
        gate = self._gate if gated else None
        if gated and gate is None:
            # the first frames do not wait for the table: they take the full-frame path (the
            # same labels) while it is built on another thread
            self.start_chroma_gate()
            gated = False
        if rgb is None and (not gated or p.refine == "grabcut"):
            rgb = i420_to_rgb(i420)  # these need the whole frame's colour
        hsv = None if gated else cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        cand = gate.take(chroma_pairs(i420)) if gated else None
        masks = {}
        for bit, side in enumerate((LEFT, RIGHT)):
            if cand is None:
                m, (mx, my) = self._ranges[side].mask_u8(hsv), (0, 0)
            else:
                c = cand & np.uint8(1 << bit)
                cx, cy, cw, ch = cv2.boundingRect(c)
                if not cw:
                    continue
                mx, my = 2 * cx, 2 * cy
                if ch >= 2 * _GATE_BAND and cv2.countNonZero(c[cy:cy + ch, cx:cx + cw]) < _GATE_SPARSE * cw * ch:
                    # scattered candidates (clutter in the glove's colours): the HSV test runs
                    # in each band's own box; the pixels between have no chance to pass
                    m = np.zeros((2 * ch, 2 * cw), np.uint8)
                    for y0 in range(cy, cy + ch, _GATE_BAND):
                        bx, by, bw, bh = cv2.boundingRect(c[y0:min(y0 + _GATE_BAND, cy + ch), cx:cx + cw])
                        if bw:
                            px, py = 2 * (cx + bx), 2 * (y0 + by)
                            m[py - my:py - my + 2 * bh, px - mx:px - mx + 2 * bw] = \
                                self._hsv_mask(side, rgb, i420, px, py, 2 * bw, 2 * bh)
                else:
                    m = self._hsv_mask(side, rgb, i420, mx, my, 2 * cw, 2 * ch)
            bx, by, bw, bh = cv2.boundingRect(m)
            if not bw:
                continue
            bx, by = bx + mx, by + my
            x0, y0, x1, y1 = max(0, bx - r), max(0, by - r), min(W, bx + bw + r), min(H, by + bh + r)
            if cand is None:
                win = m[y0:y1, x0:x1]
            else:  # the mask is 0 outside the gated box: pad the window with zeros
                win = np.zeros((y1 - y0, x1 - x0), np.uint8)
                win[by - y0:by - y0 + bh, bx - x0:bx - x0 + bw] = m[by - my:by - my + bh, bx - mx:bx - mx + bw]
            masks[side] = win, (x0, y0, x1, y1)
        if not masks:
            return self._finish(hsv, out, {})
        origin = (0, 0)
        raw_depth = depth
        if raw:
            # every blob lies inside the union of the mask boxes: metres for that window only
            x0 = min(b[0] for _, b in masks.values())
            y0 = min(b[1] for _, b in masks.values())
            x1 = max(b[2] for _, b in masks.values())
            y1 = max(b[3] for _, b in masks.values())
            depth = depth_from_uint16(depth[y0:y1, x0:x1], depth_unit_m)
            origin = (x0, y0)
        ox, oy = origin
        blobs: dict[int, Blob] = {}
        for side, (m, (x0, y0, x1, y1)) in masks.items():
            m = median_blur_mask(m, p.median_ksize)
            prev = self._prev[side][y0:y1, x0:x1] if p.temporal and self._prev[side] is not None else None
            blob = _pick_component(m, prev, p.min_area_px)
            if blob is None:
                continue
            (x, y, w, h), bm = blob
            blob = (x + x0, y + y0, w, h), bm
            if p.refine == "depth":
                blob = _depth_snap(blob, depth, p.depth_tol_m, origin)
            elif p.refine == "grabcut":
                blob = _grabcut_refine(rgb, blob)
            (x, y, w, h), bm = blob
            region = out[y:y + h, x:x + w]
            if region.shape in CV_SCALAR_SHAPES:
                region[bm > 0] += np.uint8(side)
            else:
                cv2.add(region, side, dst=region, mask=bm)  # in place; both gloves -> 3
            blobs[side] = blob
        # §3.2: overlap -> background, depth outside R_D or NaN -> background. Labels are 0
        # outside the blobs' boxes, so both tests run on the union of the boxes only.
        if blobs:
            boxes = [b[0] for b in blobs.values()]
            x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
            x1, y1 = max(b[0] + b[2] for b in boxes), max(b[1] + b[3] for b in boxes)
            sub = cv2.LUT(out[y0:y1, x0:x1], _OVERLAP_LUT)
            dh, dw = depth.shape
            if x0 >= ox and y0 >= oy and x1 - ox <= dw and y1 - oy <= dh:
                d = depth[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
            else:  # a GrabCut box grew past the window
                d = depth_from_uint16(raw_depth[y0:y1, x0:x1], depth_unit_m)
            ok = cv2.inRange(d, p.depth_min_m, p.depth_max_m)  # NaN fails the test
            out[y0:y1, x0:x1] = cv2.bitwise_and(sub, ok)
        return self._finish(hsv, out, blobs)

    def _hsv_mask(self, side: int, rgb: np.ndarray | None, i420, x: int, y: int, w: int, h: int) -> np.ndarray:
        """The ``side`` glove's HSV mask (0/255) of the ``w`` x ``h`` box at (``x``, ``y``),
        from the RGB frame or, without it, from that box's I420 planes (all four even)."""
        box = rgb[y:y + h, x:x + w] if rgb is not None else i420_box_rgb(i420, x, y, w, h)
        return self._ranges[side].mask_u8(cv2.cvtColor(box, cv2.COLOR_RGB2HSV))

    def _finish(self, hsv: np.ndarray | None, out: np.ndarray, blobs: dict[int, Blob]) -> np.ndarray:
        p = self.params
        if p.temporal:
            for side in (LEFT, RIGHT):
                self._prev[side] = out == side
        if p.adapt:
            self._adapt(hsv, out, blobs)
        return out

    def _adapt(self, hsv: np.ndarray, labels: np.ndarray, blobs: dict[int, Blob]) -> None:
        """Move each glove's S/V bounds towards the 1-99 % percentiles of this frame's labelled pixels.

        Bounds move by ``adapt_rate`` per frame and never further than 60 units from the
        seeded model, so a run of bad frames cannot drag the model onto the background.
        """
        p = self.params
        for side, base in ((LEFT, self.model.left), (RIGHT, self.model.right)):
            if side not in blobs:
                continue
            (x, y, w, h), _ = blobs[side]
            px = hsv[y:y + h, x:x + w][labels[y:y + h, x:x + w] == side]
            if len(px) < 200:
                continue
            s_lo, s_hi = _u8_percentiles(px[:, 1], 1, 99)
            v_lo, v_hi = _u8_percentiles(px[:, 2], 1, 99)
            target = np.array([s_lo - 15, s_hi + 15, v_lo - 15, v_hi + 15])
            sv = (1 - p.adapt_rate) * self._sv[side] + p.adapt_rate * target
            b = np.array([base.s_lo, base.s_hi, base.v_lo, base.v_hi], np.float64)
            sv = np.clip(sv, b - 60, b + 60)
            self._sv[side] = sv
            self._ranges[side] = base.with_sv(*sv)


def _u8_percentiles(values: np.ndarray, lo: float, hi: float) -> tuple[int, int]:
    """lo/hi percentiles of uint8 values from a 256-bin histogram (linear time, no sort)."""
    cdf = np.cumsum(np.bincount(values, minlength=256))
    n = cdf[-1]
    return int(np.searchsorted(cdf, lo / 100.0 * n)), int(np.searchsorted(cdf, hi / 100.0 * n))


def label_frame(rgb: np.ndarray, depth: np.ndarray, model: ColourModel,
                params: LabelParams = LabelParams()) -> np.ndarray:
    """Label one frame on its own (no temporal state): HxW uint8, 0 bg / 1 left / 2 right."""
    return Labeller(model, params).label(rgb, depth)


def confusion(pred: np.ndarray, truth: np.ndarray, n_classes: int = 3) -> np.ndarray:
    """n_classes x n_classes pixel confusion matrix, rows = truth, columns = prediction."""
    idx = truth.astype(np.int64).ravel() * n_classes + pred.astype(np.int64).ravel()
    return np.bincount(idx, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def f1_scores(conf: np.ndarray) -> np.ndarray:
    """Per-class F1 from a (global) confusion matrix (rows truth); NaN where a class never occurs."""
    tp = np.diag(conf).astype(np.float64)
    denom = conf.sum(0) + conf.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denom > 0, 2 * tp / denom, np.nan)
