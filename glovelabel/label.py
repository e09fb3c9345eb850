"""§3.2 auto-labelling of one RGBD frame, plus optional refinements measured by
``tools/bench/bench_ingest_f1.py`` (docs/ingest.md, docs/adr/0003-auto-labelling.md).

The method (:meth:`Labeller.label`), per frame:

1. colour -> HSV, thresholded by each glove's range into the masks M_L, M_R;
2. each mask median-blurred, and its largest 8-connected component kept (then, optionally,
   refined: pixels far from the blob's depth dropped, or GrabCut);
3. both combined into the label map S; pixels in both masks, and pixels whose depth is
   outside R_D or NaN, are background.

Labels (DESIGN §2): 0 background, 1 left hand, 2 right hand. Colour images are uint8 HxWx3
RGB; depth is float32 HxW metres (NaN invalid) on the same pixel grid.

Two fast paths give the same labels: every step works in the window around its mask (outside
it all is 0), and with the decoder's I420 planes the threshold runs only where the chroma
lets a glove pass (:mod:`glovelabel.chroma_gate`).
"""

from __future__ import annotations

import functools
import threading
from dataclasses import asdict, dataclass, fields

import cv2
import numpy as np

from glovelabel import chroma_gate, masks
from glovelabel.camera import CV_SCALAR_SHAPES, DEPTH_MAX_M, DEPTH_MIN_M, depth_from_uint16, i420_box_rgb, i420_to_rgb
from glovelabel.colour import ColourModel, HSVRange, chroma_range
from glovelabel.errors import ConfigError
from glovelabel.masks import BACKGROUND, LEFT, RIGHT, Blob  # noqa: F401  (BACKGROUND: part of this API)
from glovelabel.quality import quality_row

REFINE_CHOICES = ("none", "depth", "grabcut")
COLOUR_CHOICES = ("box", "chroma")


@dataclass(frozen=True)
class LabelParams:
    """Every labelling parameter. Defaults: §3.2, plus the refinements the F1 bench shows help.

    The thesis does not state the median kernel; 5 px (at 640x480) is the common choice.
    ``refine="depth"`` is on by default: on the synthetic benchmark it helps the weaker hand
    most and costs little (figures: docs/ingest.md, ADR 0003). ``adapt`` helps a little on
    most recordings, but when the largest blob of a frame is same-coloured clutter it adapts
    to the clutter and locks on, so it is off; so is ``temporal``, which locks on the same way.
    ``colour="chroma"`` (default) labels with each seeded range's chroma (hue and saturation)
    and V only as a lower bound (:func:`glovelabel.colour.chroma_range`): a camera's exposure
    or a lamp scales V (and leaves H and S), so the seeded V range, measured on a few frames,
    is not a property of the glove. ``colour="box", refine="none", adapt=False`` is exactly §3.2.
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
    colour: str = "chroma"  #: "box" (the seeded HSV box, §3.2) or "chroma" (H, S; V a lower bound only)
    #: "chroma": drop a blob with under this fraction of its pixels in the central half of the
    #: glove's hue interval (0 = off: measured +0.002 F1 at most for ~0.2 ms/frame, ADR 0013)
    core_min: float = 0.0
    #: "chroma" with a model without seeded chroma ranges: the V lower bound is this x the box's
    #: (darkening by 1/this still passes) and the S lower bound this x the box's (shading desaturates)
    v_floor: float = 0.6
    s_floor: float = 0.8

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
        if self.colour not in COLOUR_CHOICES:
            raise ConfigError(f"--colour must be one of {', '.join(COLOUR_CHOICES)}, got {self.colour!r}")
        if not 0 <= self.core_min < 1:
            raise ConfigError(f"--core-min must be in [0, 1), got {self.core_min}")
        if not (0 < self.v_floor <= 1 and 0 < self.s_floor <= 1):
            raise ConfigError(f"--v-floor and --s-floor must be in (0, 1], got {self.v_floor}, {self.s_floor}")

    def ranges(self, model: ColourModel) -> tuple[HSVRange, HSVRange]:
        """The (left, right) HSV ranges this labelling tests: the model's boxes (``colour="box"``)
        or its seeded chroma ranges (``"chroma"``; a model without them, from an older file:
        the boxes' :func:`~glovelabel.colour.chroma_range` with ``v_floor`` and ``s_floor``)."""
        if self.colour == "box":
            return model.left, model.right
        if model.chroma is not None:
            return model.chroma
        return tuple(chroma_range(r, self.v_floor, self.s_floor) for r in (model.left, model.right))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "LabelParams":
        """The parameters a shard or run record holds. One written before ``colour`` existed
        was labelled with the seeded box, so that is what it gets, not today's default."""
        names = {f.name for f in fields(cls)}
        return cls(**{"colour": "box", **{k: v for k, v in d.items() if k in names}})


class Labeller:
    """Labels a sequence of frames; holds the state of the temporal and adaptive options.

    ``label(rgb, depth)`` returns HxW uint8 labels (0/1/2). Feed frames in order; call
    :meth:`reset` at a discontinuity (a new segment after a seek).
    """

    def __init__(self, model: ColourModel, params: LabelParams = LabelParams()):
        self.model = model
        self.params = params
        #: the (left, right) ranges tested before any adaptation (params.ranges of the model)
        self.base_ranges = params.ranges(model)
        self._gate: np.ndarray | None = None
        self._gate_lock = threading.Lock()
        self._start_lock = threading.Lock()
        self._gate_started = False
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (temporal state) and the adapted colour ranges."""
        self._prev: dict[int, np.ndarray | None] = {LEFT: None, RIGHT: None}
        self._ranges: dict[int, HSVRange] = {LEFT: self.base_ranges[0], RIGHT: self.base_ranges[1]}
        self._sv: dict[int, np.ndarray] = {k: np.array([r.s_lo, r.s_hi, r.v_lo, r.v_hi], np.float64)
                                           for k, r in self._ranges.items()}

    @property
    def current_ranges(self) -> tuple[HSVRange, HSVRange]:
        """The (left, right) HSV ranges used for the next frame (differ from the model if adapting)."""
        return self._ranges[LEFT], self._ranges[RIGHT]

    def chroma_gate(self) -> np.ndarray:
        """The tested (left, right) ranges' :func:`glovelabel.chroma_gate.build_table`, built once
        (thread-safe; waits for a build already running)."""
        with self._gate_lock:
            if self._gate is None:
                self._gate = chroma_gate.build_table(self.base_ranges)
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
        """HxW uint8 labels of one frame (see :meth:`label_with_quality`, which also gives the
        frame's quality row)."""
        return self.label_with_quality(rgb, depth, depth_unit_m, i420=i420)[0]

    def label_with_quality(self, rgb: np.ndarray | None, depth: np.ndarray, depth_unit_m: float | None = None, *,
                           i420: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """HxW uint8 labels of one frame: RGB uint8 HxWx3, depth float32 HxW metres (NaN invalid),
        or the depth's uint16 integers (0 invalid) with ``depth_unit_m`` metres per step: then
        only the windows around the gloves are converted to metres (the labels are the same).

        ``i420``: the decoder's planes that ``rgb`` is the OpenCV conversion of ((3H/2) x W,
        BT.601 video range). Then the HSV test runs only inside the box of pixels whose chroma
        can pass it (:meth:`chroma_gate`), with the same labels. Ignored with ``adapt`` (its
        ranges change per frame). ``rgb`` may be None when ``i420`` is given: only the tested
        boxes are converted then.
        """
        _check_frame(rgb, depth, depth_unit_m, i420)
        gate = self._usable_gate(depth.shape, i420)
        if rgb is None and (gate is None or self.params.refine == "grabcut"):
            rgb = i420_to_rgb(i420)  # these need the whole frame's colour
        hsv = None if gate is not None else cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        # 1. M_L, M_R, each as the window around it that the later steps need
        colour = self._colour_masks(hsv, rgb, i420, gate, depth.shape)
        metres = _Metres(depth, depth_unit_m, [box for _, box in colour.values()])
        # 2. per glove: median blur, largest component, refinement
        blobs: dict[int, Blob] = {}
        found: dict[int, tuple[int, int, float]] = {}  # side -> (blob px before refining, rival's px, core)
        for side, (m, box) in colour.items():
            blob, n_blob, n_rival, core = self._glove_blob(side, m, box, rgb, metres, i420)
            found[side] = n_blob, n_rival, core
            if blob is not None:
                blobs[side] = blob
        # 3. S; overlap, depth outside R_D or NaN -> background
        out = _combine(blobs, depth.shape, metres, self.params.depth_min_m, self.params.depth_max_m)
        return self._finish(hsv, out, blobs), quality_row(out, blobs, found)

    def _usable_gate(self, shape: tuple[int, int], i420) -> np.ndarray | None:
        """The chroma gate's table when this frame can use it (planes of its size, even sides,
        fixed ranges, table built), else None: the HSV test then covers the whole frame."""
        H, W = shape
        if (i420 is None or self.params.adapt or H % 2 or W % 2
                or i420.shape != (H * 3 // 2, W) or i420.dtype != np.uint8):
            return None
        gate = self._gate
        if gate is None:
            # the first frames do not wait for the table: they take the full-frame path (the
            # same labels) while it is built on another thread
            self.start_chroma_gate()
        return gate

    def _colour_masks(self, hsv: np.ndarray | None, rgb: np.ndarray | None, i420, gate: np.ndarray | None,
                      shape: tuple[int, int]) -> dict[int, tuple[np.ndarray, tuple[int, int, int, int]]]:
        """Side -> (mask, (x0, y0, x1, y1)): the side's u8 HSV mask in the window of the frame
        around its pixels plus the blur radius (frame pixels; sides with no pixel left out).
        From ``hsv`` of the whole frame, or, with the ``gate``, from the candidate boxes only."""
        pad = self.params.median_ksize // 2
        cand = gate.take(chroma_gate.chroma_pairs(i420)) if gate is not None else None
        out = {}
        for bit, side in enumerate((LEFT, RIGHT)):
            if cand is None:
                m, origin = self._ranges[side].mask_u8(hsv), (0, 0)
            else:
                got = chroma_gate.gated_mask(cand, bit, functools.partial(self._hsv_mask, side, rgb, i420))
                if got is None:
                    continue
                m, origin = got
            win = masks.nonzero_window(m, pad, origin, shape)
            if win is not None:
                out[side] = win
        return out

    def _hsv_mask(self, side: int, rgb: np.ndarray | None, i420, x: int, y: int, w: int, h: int) -> np.ndarray:
        """The ``side`` glove's HSV mask (0/255) of the ``w`` x ``h`` box at (``x``, ``y``),
        from the RGB frame or, without it, from that box's I420 planes (all four even)."""
        box = rgb[y:y + h, x:x + w] if rgb is not None else i420_box_rgb(i420, x, y, w, h)
        return self._ranges[side].mask_u8(cv2.cvtColor(box, cv2.COLOR_RGB2HSV))

    def _glove_blob(self, side: int, m: np.ndarray, box: tuple[int, int, int, int], rgb: np.ndarray | None,
                    metres: "_Metres", i420=None) -> tuple[Blob | None, int, int, float]:
        """One glove's blob (frame pixels) from its colour mask ``m``, the window ``box``
        (x0, y0, x1, y1) of the frame: blurred, its largest component (or, with ``temporal``,
        the one overlapping the previous frame's), refined; None when nothing is left or (with
        ``colour="chroma"`` and ``core_min`` > 0) under ``core_min`` of it lies in the centre of
        the glove's hue. With it: the component's pixels before refining, the largest other
        component's, and that centre fraction (NaN when not computed)."""
        p = self.params
        x0, y0, x1, y1 = box
        prev = self._prev[side][y0:y1, x0:x1] if p.temporal and self._prev[side] is not None else None
        blurred = masks.median_blur(m, p.median_ksize)
        blob, rival = masks.chosen_component(blurred, p.min_area_px, prefer=prev)
        if blob is None:
            return None, 0, rival, 0.0
        if p.colour == "chroma" and prev is None and rival >= _RIVAL_CHECK * np.count_nonzero(blob[1]):
            blob, rival = self._core_component(side, blurred, box, rgb, i420, metres.raw.shape, blob, rival)
        (x, y, w, h), bm = blob
        blob, n = ((x + x0, y + y0, w, h), bm), int(np.count_nonzero(bm))
        core = float("nan")
        if p.core_min > 0 and p.colour == "chroma":
            # a blob that passes the range only near its hue edges is another object's
            # colour (a look-alike a few units off, the glove out of view): not the glove
            core = self._core_fraction(side, blob, rgb, i420, metres.raw.shape)
            if core < p.core_min:
                return None, n, rival, core
        if p.refine == "depth":
            return _depth_snap(blob, metres.window, p.depth_tol_m, metres.origin), n, rival, core
        if p.refine == "grabcut":
            return _grabcut_refine(rgb, blob), n, rival, core
        return blob, n, rival, core

    def _core_mask(self, side: int, rgb, i420, shape: tuple[int, int], x0: int, y0: int, x1: int,
                   y1: int, step: int = 1) -> np.ndarray:
        """u8 mask of the frame box [x0, x1) x [y0, y1) (every ``step``-th row and column from
        its top-left pixel): pixels in the central half of the ``side`` glove's tested hue
        interval (its S and V bounds as tested). From the RGB frame or, without it, from the
        box's I420 planes (converted even-aligned): the same pixels either way."""
        r = self._ranges[side]
        width = (r.h_hi - r.h_lo) % 180
        q = max(1, width // 4)
        core = HSVRange((r.h_lo + q) % 180, (r.h_lo + width - q) % 180, r.s_lo, r.s_hi, r.v_lo, r.v_hi)
        H, W = shape
        ex0, ey0 = x0 & ~1, y0 & ~1
        ex1, ey1 = min(x1 + (x1 & 1), W), min(y1 + (y1 & 1), H)
        if rgb is not None:
            win = rgb[y0:y1:step, x0:x1:step]
        else:
            win = i420_box_rgb(i420, ex0, ey0, ex1 - ex0, ey1 - ey0)[y0 - ey0:y1 - ey0:step, x0 - ex0:x1 - ex0:step]
        return core.mask_u8(cv2.cvtColor(np.ascontiguousarray(win), cv2.COLOR_RGB2HSV))

    def _core_component(self, side: int, blurred: np.ndarray, box: tuple[int, int, int, int], rgb, i420,
                        shape: tuple[int, int], blob: Blob, rival: int) -> tuple[Blob, int]:
        """When two blobs of the glove's colour are close in size: the one with the most
        pixels in the central half of the glove's hue interval (a look-alike object a few
        hue units off the glove passes the range near its edge; the glove fills its centre),
        and the other's pixels. Window pixels as :meth:`_glove_blob`'s; the rare path."""
        x0, y0, x1, y1 = box
        comps = list(masks.components(blurred, max(self.params.min_area_px, _RIVAL_CHECK * rival)))
        if len(comps) < 2:
            return blob, rival
        cm = self._core_mask(side, rgb, i420, shape, x0, y0, x1, y1)
        counts = [int(np.count_nonzero(cm[c.box[1]:c.box[1] + c.box[3], c.box[0]:c.box[0] + c.box[2]][c.mask]))
                  for c in comps]
        k = int(np.argmax(counts))
        c = comps[k]
        others = [o.area for j, o in enumerate(comps) if j != k]
        return (c.box, c.mask.view(np.uint8) * np.uint8(255)), max(others)

    def _core_fraction(self, side: int, blob: Blob, rgb, i420, shape: tuple[int, int]) -> float:
        """Fraction of ``blob``'s pixels (frame box) in the centre of the glove's hue interval,
        counted on every 2nd row and column (a statistic: a quarter of the conversions)."""
        (x, y, w, h), bm = blob
        sub = bm[::2, ::2]
        n = int(np.count_nonzero(sub))
        if not n:
            return 0.0
        cm = self._core_mask(side, rgb, i420, shape, x, y, x + w, y + h, step=2)
        return int(np.count_nonzero(cm[sub > 0])) / n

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
        for side, base in ((LEFT, self.base_ranges[0]), (RIGHT, self.base_ranges[1])):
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


def _check_frame(rgb: np.ndarray | None, depth: np.ndarray, depth_unit_m: float | None, i420) -> None:
    """ConfigError unless colour (RGB, or the I420 planes when ``rgb`` is None) and depth are
    on one pixel grid, and ``depth_unit_m`` comes with uint16 depth only."""
    if rgb is None:  # the decoder's planes only (read with ReadOptions(rgb=False))
        if i420 is None or len(i420.shape) != 2 or i420.dtype != np.uint8:
            raise ConfigError("label() needs the RGB colour or the I420 planes")
        if i420.shape[0] * 2 % 3 or i420.shape != (depth.shape[0] * 3 // 2, depth.shape[1]):
            raise ConfigError(f"I420 planes {i420.shape[1]}x{i420.shape[0]} do not fit depth "
                              f"{depth.shape[1]}x{depth.shape[0]}")
    elif rgb.shape[:2] != depth.shape:
        raise ConfigError(f"colour {rgb.shape[1]}x{rgb.shape[0]} and depth {depth.shape[1]}x{depth.shape[0]} "
                          "are not on the same pixel grid")
    if depth_unit_m is not None and depth.dtype != np.uint16:
        raise ConfigError(f"depth_unit_m is for uint16 depth, got {depth.dtype}")


class _Metres:
    """A frame's depth in metres where the labelling reads it. Float depth is metres already
    (the whole frame); uint16 depth (``unit_m`` metres per step) is converted once for the
    union of ``boxes`` (x0, y0, x1, y1), which holds every blob of the colour masks."""

    def __init__(self, depth: np.ndarray, unit_m: float | None, boxes: list[tuple[int, int, int, int]]):
        self.raw, self.unit_m = depth, unit_m
        self.window, self.origin = depth, (0, 0)  #: the converted window and its top-left (x, y)
        if unit_m is not None and boxes:
            x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
            x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
            self.window, self.origin = depth_from_uint16(depth[y0:y1, x0:x1], unit_m), (x0, y0)

    def box(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """Metres of the frame box [x0, x1) x [y0, y1)."""
        ox, oy = self.origin
        dh, dw = self.window.shape
        if x0 >= ox and y0 >= oy and x1 - ox <= dw and y1 - oy <= dh:
            return self.window[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
        return depth_from_uint16(self.raw[y0:y1, x0:x1], self.unit_m)  # a GrabCut box grew past the window


#: a rival blob of at least this fraction of the chosen one's pixels makes the labeller
#: compare them by their pixels in the centre of the glove's hue interval (Labeller._core_component)
_RIVAL_CHECK = 0.3

#: --refine depth: the blob's median depth comes from a histogram of 1 mm bins over 0-16.384 m
#: (a cv2 call that releases the GIL, unlike np.median; 1 mm against a 10 cm tolerance)
_SNAP_BINS, _SNAP_MAX_M = 16384, 16.384
_SNAP_BLOCKS = 128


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
    # (the same bin as one cumsum over all 16384, summing far fewer)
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
    # the blob shrunk by 4 px is surely glove, its 2 px rim maybe background, beyond surely
    gc = np.full(c.shape, cv2.GC_BGD, np.uint8)
    gc[masks.grow(c, 2)] = cv2.GC_PR_BGD
    gc[c > 0] = cv2.GC_PR_FGD
    gc[masks.shrink(c, 4)] = cv2.GC_FGD
    if not (gc == cv2.GC_BGD).any() or not (gc == cv2.GC_FGD).any():
        return blob
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(np.ascontiguousarray(rgb[y0:y1, x0:x1, ::-1]), gc, None, bgd, fgd, iterations,
                cv2.GC_INIT_WITH_MASK)
    return (x0, y0, x1 - x0, y1 - y0), ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8) * np.uint8(255)


#: overlap (1 + 2 = 3, both gloves) -> background; the other values pass
_OVERLAP_LUT = np.array([0, 1, 2, 0] + [0] * 252, np.uint8)


def _combine(blobs: dict[int, Blob], shape: tuple[int, int], metres: _Metres,
             depth_min_m: float, depth_max_m: float) -> np.ndarray:
    """§3.2's S (HxW uint8) from the blobs (side -> blob, frame pixels): a pixel in both is
    background, and so is one whose depth is outside [depth_min_m, depth_max_m] or NaN.
    Labels are 0 outside the blobs' boxes, so both tests run on the union of the boxes only."""
    out = np.zeros(shape, np.uint8)
    if not blobs:
        return out
    for side, ((x, y, w, h), bm) in blobs.items():
        region = out[y:y + h, x:x + w]
        if region.shape in CV_SCALAR_SHAPES:
            region[bm > 0] += np.uint8(side)
        else:
            cv2.add(region, side, dst=region, mask=bm)  # in place; both gloves -> 3
    boxes = [b[0] for b in blobs.values()]
    x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    x1, y1 = max(b[0] + b[2] for b in boxes), max(b[1] + b[3] for b in boxes)
    sub = cv2.LUT(out[y0:y1, x0:x1], _OVERLAP_LUT)
    ok = cv2.inRange(metres.box(x0, y0, x1, y1), depth_min_m, depth_max_m)  # NaN fails the test
    out[y0:y1, x0:x1] = cv2.bitwise_and(sub, ok)
    return out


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
