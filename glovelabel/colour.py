"""Glove colour model (§3.2): one HSV range per glove, seeded by GrabCut or proposed automatically.

All HSV values are in OpenCV's 8-bit units: H 0..179 (degrees / 2, wrapping at red),
S and V 0..255. A range with ``h_lo > h_hi`` wraps through red (e.g. 170..8).
Images are uint8 HxWx3 **RGB**; depth is float32 HxW metres with NaN invalid.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from glovelabel import __version__, masks
from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M
from glovelabel.errors import ConfigError, InputError

#: Schema name / version of the colour-model JSON.
MODEL_SCHEMA = "glovelabel.colour_model"
MODEL_SCHEMA_VERSION = 1

Rect = tuple[int, int, int, int]  # x (column), y (row), width, height in pixels of the colour image


@dataclass(frozen=True)
class HSVRange:
    """An axis-aligned box in OpenCV HSV (H 0..179, S/V 0..255); ``h_lo > h_hi`` wraps at red."""

    h_lo: int
    h_hi: int
    s_lo: int
    s_hi: int
    v_lo: int
    v_hi: int

    def __post_init__(self) -> None:
        for name, top in (("h_lo", 179), ("h_hi", 179), ("s_lo", 255), ("s_hi", 255), ("v_lo", 255), ("v_hi", 255)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or not 0 <= int(v) <= top:
                raise ConfigError(f"HSV range: {name} must be an integer in 0..{top}, got {v!r}")
        if self.s_lo > self.s_hi or self.v_lo > self.v_hi:
            raise ConfigError(f"HSV range: S/V lower bound above upper bound in {self}")

    @property
    def wraps(self) -> bool:
        """True when the hue interval passes through red (179 -> 0)."""
        return self.h_lo > self.h_hi

    @property
    def hue_centre(self) -> float:
        """Centre of the hue interval in OpenCV hue units (0..180), wrap-aware."""
        width = (self.h_hi - self.h_lo) % 180
        return (self.h_lo + width / 2.0) % 180

    def mask_u8(self, hsv: np.ndarray) -> np.ndarray:
        """HxW uint8 mask (255 inside the range) of an HxWx3 uint8 HSV image."""
        if not self.wraps:
            return cv2.inRange(hsv, (self.h_lo, self.s_lo, self.v_lo), (self.h_hi, self.s_hi, self.v_hi))
        a = cv2.inRange(hsv, (self.h_lo, self.s_lo, self.v_lo), (179, self.s_hi, self.v_hi))
        b = cv2.inRange(hsv, (0, self.s_lo, self.v_lo), (self.h_hi, self.s_hi, self.v_hi))
        return cv2.bitwise_or(a, b)

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        """HxW bool mask of the pixels of an HxWx3 uint8 HSV image inside the range."""
        return self.mask_u8(hsv) > 0

    def with_sv(self, s_lo: int, s_hi: int, v_lo: int, v_hi: int) -> "HSVRange":
        """Same hue interval, new S/V bounds (clipped to 0..255)."""
        c = lambda x: int(np.clip(round(x), 0, 255))  # noqa: E731
        return HSVRange(self.h_lo, self.h_hi, c(s_lo), c(s_hi), c(v_lo), c(v_hi))

    def to_dict(self) -> dict:
        return {k: int(getattr(self, k)) for k in ("h_lo", "h_hi", "s_lo", "s_hi", "v_lo", "v_hi")}

    @classmethod
    def from_dict(cls, d: dict) -> "HSVRange":
        return cls(*(int(d[k]) for k in ("h_lo", "h_hi", "s_lo", "s_hi", "v_lo", "v_hi")))

    @classmethod
    def from_pixels(cls, hsv_pixels: np.ndarray, lo_pct: float = 1.0, hi_pct: float = 99.0,
                    hue_margin: int = 6, sv_margin: int = 10, min_rel_sat: float = 0.4,
                    hue_window: float = 15.0) -> "HSVRange":
        """Robust range of Nx3 uint8 HSV pixels: hue by circular statistics, S/V by percentiles.

        Hue offsets are taken from the circular mean, so a red glove whose pixels straddle
        179/0 gives a wrapped range instead of the whole circle. Pixels far less saturated
        than the median (S < ``min_rel_sat`` x median: background grey that GrabCut let in,
        whose hue is noise) are left out first, then S/V come from the pixels inside the hue
        interval. Only pixels within ``hue_window`` of the dominant hue (the peak of the
        circular hue histogram) count, so another colour inside the seed (the other glove in
        front of this one, a sleeve) cannot widen the range. Margins are in HSV units.
        """
        px = np.asarray(hsv_pixels).reshape(-1, 3)
        if len(px) < 20:
            raise ConfigError(f"too few glove pixels to estimate a colour range ({len(px)} < 20)")
        sat = px[:, 1].astype(np.float64)
        px = px[sat >= min_rel_sat * np.median(sat)]
        peak = float(np.argmax(_smooth_circular(np.bincount(px[:, 0], minlength=180)[:180].astype(np.float64))))
        d = np.abs((px[:, 0].astype(np.float64) - peak + 90.0) % 180.0 - 90.0)
        px = px[d <= hue_window]
        h = px[:, 0].astype(np.float64)
        mean_h = circular_mean_hue(h)
        off = (h - mean_h + 90.0) % 180.0 - 90.0
        o_lo, o_hi = np.percentile(off, [lo_pct, hi_pct])
        o_lo, o_hi = o_lo - hue_margin, o_hi + hue_margin
        if o_hi - o_lo >= 179:
            h_lo, h_hi = 0, 179
        else:
            h_lo = int(np.floor(mean_h + o_lo)) % 180
            h_hi = int(np.ceil(mean_h + o_hi)) % 180
        inside = px[cls(h_lo, h_hi, 0, 255, 0, 255).mask(px[None, :, :])[0]]
        px = inside if len(inside) >= 20 else px
        s_lo, s_hi = np.percentile(px[:, 1], [lo_pct, hi_pct])
        v_lo, v_hi = np.percentile(px[:, 2], [lo_pct, hi_pct])
        return cls(h_lo, h_hi, 0, 0, 0, 0).with_sv(s_lo - sv_margin, s_hi + sv_margin,
                                                   v_lo - sv_margin, v_hi + sv_margin)


def chroma_range(r: HSVRange, v_floor: float = 0.6, s_floor: float = 0.8) -> HSVRange:
    """``r``'s chroma, with brightness only as a lower bound: hue as seeded, S from
    ``s_floor`` x ``r.s_lo`` to ``r.s_hi``, V from ``v_floor`` x ``r.v_lo`` to 255 (HSV units).

    Why: a camera's gain or a brighter lamp multiplies R, G and B alike, which scales V and
    leaves H and S (until a channel clips, which lowers S a little); the V range seeded on a
    few frames then fails the glove as it brightens or darkens (issue 17). No upper bound on V
    lets any brightening pass; the lower bound stays (below it hue and saturation are noise)
    but at ``v_floor`` of the seeded one, so the glove passes down to that gain. Dark shading
    and video compression desaturate, hence ``s_floor``; the S upper bound stays (a gain does
    not raise S, and it keeps a more saturated look-alike out). The measured effect: docs/adr/0013.
    """
    return r.with_sv(r.s_lo * s_floor, r.s_hi, r.v_lo * v_floor, 255)


#: narrow_against: the positives' histogram is spread over +-this many H and S units
_NARROW_SPREAD_H, _NARROW_SPREAD_S = 3, 10
_NARROW_MIN_GAIN = 0.05
_NARROW_SAMPLE = 20000
#: narrow_against counts a glove pixel kept this many times a negative passed: a disconnected
#: blob of the glove's colour is mostly dropped by the largest-component step anyway, so a cut
#: must pay twice (at 1 the S floor rose far enough to cost held-out auto-seeded gloves ~2 % F1)
_POS_WEIGHT = 2.0


def narrow_against(r: HSVRange, pos: np.ndarray, neg: np.ndarray, max_loss: float = 0.15,
                   floors: Sequence[tuple[int, int]] = ()) -> HSVRange:
    """``r`` narrowed (never widened) so that of the Nx3 uint8 HSV pixels inside it, as many
    glove pixels ``pos`` pass and as few other-blob pixels ``neg`` (a look-alike object, a
    sleeve, a wooden table or skin of a near hue) as possible.

    Searched: the hue interval, the S upper bound and, from ``floors`` ((S lower, V lower)
    pairs, each at least ``r``'s), the lower bounds: the box maximising ``2 x kept pos - passed
    neg`` (pixel counts; the positives spread over +-3 H and +-10 S units first) among those
    keeping at least ``1 - max_loss`` of the positives, ties to the widest. ``r`` itself when
    that takes fewer negatives away than 5 % of the positives (stray pixels).

    Why counts: the labeller keeps one connected blob per glove, so what matters is whether
    another blob stays bigger than the glove's; a cut that costs the glove a few rim pixels
    and takes the other blob's bulk away wins.
    """
    width = (r.h_hi - r.h_lo) % 180  # the interval is the offsets 0..width from h_lo
    pos, neg = np.asarray(pos).reshape(-1, 3), np.asarray(neg).reshape(-1, 3)
    if len(neg) == 0 or len(pos) < 20 or width > 60:
        return r
    pos, neg = pos[r.mask(pos[None])[0]], neg[r.mask(neg[None])[0]]
    n_pos, n_neg = len(pos), len(neg)
    if n_neg == 0 or n_pos < 20:
        return r
    # at most _NARROW_SAMPLE pixels of each, every k-th, counted k times: the same histograms
    # to sampling noise, in a fraction of the time (seeding runs it per glove and floor)
    kp, kn = max(1, n_pos // _NARROW_SAMPLE), max(1, n_neg // _NARROW_SAMPLE)
    pos_s, neg_s = pos[::kp], neg[::kn]
    best, best_score = r, -np.inf
    for s_lo, v_lo in [(r.s_lo, r.v_lo), *floors]:
        cand = HSVRange(r.h_lo, r.h_hi, max(r.s_lo, int(s_lo)), r.s_hi, max(r.v_lo, int(v_lo)), r.v_hi)
        got = _best_hue_s_box(cand, pos_s, neg_s, (1 - max_loss) * n_pos, (kp, kn))
        if got is not None and got[1] > best_score + 1e-9:
            best, best_score = got
    n_left = int(np.count_nonzero(best.mask(neg[None])[0]))
    if not np.isfinite(best_score) or n_neg - n_left < _NARROW_MIN_GAIN * n_pos:
        return r
    return best


def _best_hue_s_box(r: HSVRange, pos: np.ndarray, neg: np.ndarray, min_kept: float,
                    weights: tuple[int, int] = (1, 1)) -> tuple[HSVRange, float] | None:
    """The hue interval and S upper bound inside ``r`` (its lower bounds fixed) maximising
    kept positives (spread) - passed negatives, with at least ``min_kept`` positives kept
    (raw counts); each positive / negative counts ``weights`` times (a sample's); None when
    none keeps that many."""
    width = (r.h_hi - r.h_lo) % 180
    n, ns = width + 1, r.s_hi - r.s_lo + 1

    def inside(px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o = (px[:, 0].astype(np.int64) - r.h_lo) % 180
        ok = (o <= width) & (px[:, 1] >= r.s_lo) & (px[:, 1] <= r.s_hi) & (px[:, 2] >= r.v_lo) & (px[:, 2] <= r.v_hi)
        return o[ok], px[ok, 1].astype(np.int64) - r.s_lo

    def prefix(o: np.ndarray, s_: np.ndarray, w: int, spread: tuple[int, int] = (0, 0)) -> np.ndarray:
        hist = np.bincount(o * ns + s_, minlength=n * ns).reshape(n, ns).astype(np.float32) * np.float32(w)
        if spread != (0, 0):
            hist = cv2.blur(hist, (2 * spread[1] + 1, 2 * spread[0] + 1), borderType=cv2.BORDER_CONSTANT)
        c = np.zeros((n + 1, ns + 1))
        c[1:, 1:] = hist.cumsum(0).cumsum(1)
        return c

    po, ps = inside(pos)
    no, nss = inside(neg)
    if len(po) * weights[0] < min_kept:
        return None
    # the positives spread by the seeding's margins: the glove's hue and S vary from the seed
    # frames' over a recording, so a bin next to the glove's counts as the glove's too and the
    # margins survive a few scattered negatives; the loss bound counts the raw positives
    cs = prefix(po, ps, weights[0], (_NARROW_SPREAD_H, _NARROW_SPREAD_S))
    cr, cn = prefix(po, ps, weights[0]), prefix(no, nss, weights[1])
    a, b = np.arange(n)[:, None, None], np.arange(n)[None, :, None]
    t = np.arange(ns)[None, None, :]
    kept = cs[b + 1, t + 1] - cs[a, t + 1]  # hue offsets a..b, S s_lo..s_lo + t
    raw = cr[b + 1, t + 1] - cr[a, t + 1]
    passed = cn[b + 1, t + 1] - cn[a, t + 1]
    score = np.where((a <= b) & (raw >= min_kept), _POS_WEIGHT * kept - passed, -np.inf)
    k = np.unravel_index(np.argmax(score + 1e-6 * kept), score.shape)  # ties: the widest
    if not np.isfinite(score[k]):
        return None
    ia, ib, it = (int(v) for v in k)
    return HSVRange((r.h_lo + ia) % 180, (r.h_lo + ib) % 180, r.s_lo, r.s_lo + it, r.v_lo, r.v_hi), float(score[k])


def other_blob_pixels(hsv: np.ndarray, test: HSVRange, exclude: np.ndarray, ok: np.ndarray,
                      min_px: float, ksize: int = 5) -> np.ndarray:
    """Nx3 HSV pixels of the blobs (at least ``min_px`` pixels after a ``ksize`` median) that
    pass ``test`` outside ``exclude`` (HxW bool: the glove, its rectangle) where ``ok`` (valid
    depth): what the labeller could take for the glove. Specks do not count: the largest
    component drops them anyway."""
    m = test.mask_u8(hsv)
    m[exclude | ~ok] = 0
    out = [np.zeros((0, 3), np.uint8)]
    win = masks.nonzero_window(m, ksize // 2)
    if win is None:
        return out[0]
    w, (x0, y0, _, _) = win
    for comp in masks.components(masks.median_blur(w, ksize), min_px):
        x, y, cw, ch = comp.box
        out.append(hsv[y0 + y:y0 + y + ch, x0 + x:x0 + x + cw][comp.mask])
    return np.concatenate(out)


def circular_mean_hue(h: np.ndarray) -> float:
    """Circular mean of OpenCV hues (0..179, period 180), in the same units, in [0, 180)."""
    a = np.asarray(h, dtype=np.float64) * (np.pi / 90.0)
    return float(np.degrees(np.arctan2(np.sin(a).mean(), np.cos(a).mean())) / 2.0) % 180.0


def hue_distance(a: float, b: float) -> float:
    """Distance between two OpenCV hues on the 180-unit circle."""
    d = abs(float(a) - float(b)) % 180.0
    return min(d, 180.0 - d)


@dataclass(frozen=True)
class ColourModel:
    """HSV ranges of the LEFT (label 1) and RIGHT (label 2) glove plus how they were obtained.

    ``provenance`` records tool version, recording, seed frames, rectangles and method
    (``"grabcut-rect"``, ``"auto"`` or ``"manual"``).
    """

    left: HSVRange
    right: HSVRange
    provenance: dict = field(default_factory=dict, compare=False)
    #: (left, right) ranges of the chroma model (:func:`seeded_chroma`) that
    #: ``LabelParams(colour="chroma")`` tests; None (older model files, hand-written ones):
    #: :func:`chroma_range` of the boxes
    chroma: tuple[HSVRange, HSVRange] | None = None

    def swapped(self) -> "ColourModel":
        """The same model with the two gloves exchanged (records it in the provenance)."""
        prov = dict(self.provenance)
        prov["swapped"] = not prov.get("swapped", False)
        return ColourModel(self.right, self.left, prov, self.chroma[::-1] if self.chroma else None)

    def to_dict(self) -> dict:
        d = {"schema": MODEL_SCHEMA, "schema_version": MODEL_SCHEMA_VERSION,
             "left": self.left.to_dict(), "right": self.right.to_dict(),
             "provenance": self.provenance}
        if self.chroma is not None:  # optional: model files without it still load, and old tools ignore it
            d["chroma"] = {"left": self.chroma[0].to_dict(), "right": self.chroma[1].to_dict()}
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str | os.PathLike | None = None) -> "ColourModel":
        """Parse :meth:`to_dict` output; a malformed dict raises :class:`InputError` naming ``source``."""
        try:
            if d.get("schema") != MODEL_SCHEMA:
                raise ValueError(f"not a colour model (schema {d.get('schema')!r}, expected {MODEL_SCHEMA!r})")
            if int(d.get("schema_version", 0)) > MODEL_SCHEMA_VERSION:
                raise ValueError(f"schema_version {d['schema_version']} is newer than this tool "
                                 f"({MODEL_SCHEMA_VERSION})")
            chroma = d.get("chroma")
            return cls(HSVRange.from_dict(d["left"]), HSVRange.from_dict(d["right"]),
                       dict(d.get("provenance", {})),
                       (HSVRange.from_dict(chroma["left"]), HSVRange.from_dict(chroma["right"])) if chroma else None)
        except (KeyError, TypeError, ValueError, ConfigError, AttributeError) as e:
            msg = str(e) if not isinstance(e, KeyError) else f"missing key {e}"
            raise InputError(source, f"bad colour model: {msg}") from None

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str | os.PathLike | None = None) -> "ColourModel":
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(source, f"colour model is not valid JSON ({e.msg} at line {e.lineno})") from None
        if not isinstance(d, dict):
            raise InputError(source, "colour model must be a JSON object")
        return cls.from_dict(d, source)

    def save(self, path: str | os.PathLike) -> None:
        """Write the model atomically as JSON."""
        from glovelabel.atomic import write_text

        write_text(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ColourModel":
        p = Path(path)
        if not p.is_file():
            raise InputError(p, "colour model file not found")
        return cls.from_json(p.read_text(encoding="utf-8"), p)


def parse_rect(text: str, option: str = "--left") -> Rect:
    """Parse ``"X,Y,W,H"`` (pixels of the colour image; X column, Y row)."""
    try:
        x, y, w, h = (int(round(float(v))) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"{option} must be X,Y,W,H (four integers), got {text!r}") from None
    if w < 4 or h < 4 or x < 0 or y < 0:
        raise ConfigError(f"{option}: rectangle must have x,y >= 0 and width,height >= 4, got {text!r}")
    return x, y, w, h


def valid_depth(depth: np.ndarray | None, shape: tuple[int, int],
                depth_min_m: float = DEPTH_MIN_M, depth_max_m: float = DEPTH_MAX_M) -> np.ndarray:
    """HxW bool: depth (metres) finite and inside [depth_min_m, depth_max_m]; all True if depth is None."""
    if depth is None:
        return np.ones(shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        return (depth >= depth_min_m) & (depth <= depth_max_m)


def grabcut_rect(rgb: np.ndarray, rect: Rect, iterations: int = 5, max_side: int = 160) -> np.ndarray:
    """Foreground of ``cv2.grabCut`` (GC_INIT_WITH_RECT) inside ``rect`` as an HxW bool mask.

    ``rect`` is clipped to the image; GrabCut needs some background outside it, so a rectangle
    covering the whole image is shrunk by one pixel. GrabCut runs on a crop of the rectangle
    plus a margin of its size: the background model then describes the glove's
    surroundings. The crop is downscaled so its longer side is at most ``max_side`` pixels
    (GrabCut's cost grows with the crop's pixels; ADR 0003) and the mask scaled back up;
    colour statistics do not need full-resolution masks. Deterministic: OpenCV's RNG is reseeded.
    """
    h, w = rgb.shape[:2]
    x, y, rw, rh = rect
    x0, y0 = max(0, min(x, w - 2)), max(0, min(y, h - 2))
    x1, y1 = max(x0 + 2, min(x + rw, w)), max(y0 + 2, min(y + rh, h))
    if x0 == 0 and y0 == 0 and x1 == w and y1 == h:
        x0, y0, x1, y1 = 1, 1, w - 1, h - 1
    m = max(16, max(x1 - x0, y1 - y0))
    cx0, cy0, cx1, cy1 = max(0, x0 - m), max(0, y0 - m), min(w, x1 + m), min(h, y1 + m)
    crop = np.ascontiguousarray(rgb[cy0:cy1, cx0:cx1, ::-1])
    ch, cw = crop.shape[:2]
    f = min(1.0, max_side / max(ch, cw))
    r = (x0 - cx0, y0 - cy0, x1 - x0, y1 - y0)
    if f < 1.0:
        crop = cv2.resize(crop, (max(4, round(cw * f)), max(4, round(ch * f))), interpolation=cv2.INTER_AREA)
        r = tuple(max(1, int(round(v * f))) for v in r)
    mask = np.zeros(crop.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut's GMM init uses k-means with OpenCV's global RNG
    cv2.grabCut(crop, mask, r, bgd, fgd, iterations, cv2.GC_INIT_WITH_RECT)
    fg = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
    if f < 1.0:
        fg = cv2.resize(fg, (cw, ch), interpolation=cv2.INTER_NEAREST)
        # the upscaled boundary is blocky and holds mixed glove/background pixels: drop it
        k = 2 * int(np.ceil(1.0 / f)) + 1
        fg = cv2.erode(fg, np.ones((k, k), np.uint8))
    out = np.zeros((h, w), bool)
    out[cy0:cy1, cx0:cx1] = fg > 0
    return out


def seed_from_rectangles(images: Sequence[np.ndarray], left_rects: Sequence[Rect], right_rects: Sequence[Rect],
                         depths: Sequence[np.ndarray | None] | None = None, *,
                         lo_pct: float = 1.0, hi_pct: float = 99.0, iterations: int = 5,
                         depth_min_m: float = DEPTH_MIN_M, depth_max_m: float = DEPTH_MAX_M,
                         provenance: dict | None = None) -> ColourModel:
    """§3.2 seeding: GrabCut each glove's rectangle on each seed image, pool pixels, fit HSV ranges.

    ``images`` are RGB uint8; one rectangle per image and glove (pixels of that image). Pixels
    with depth (metres) outside [depth_min_m, depth_max_m] are left out when depths are given.
    """
    if not (len(images) == len(left_rects) == len(right_rects)) or not images:
        raise ConfigError("seeding needs one left and one right rectangle per seed image")
    depths = list(depths) if depths is not None else [None] * len(images)
    pools: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    n_fg = {"left": 0, "right": 0}
    for img, dep, lr, rr in zip(images, depths, left_rects, right_rects, strict=True):
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        ok = valid_depth(dep, img.shape[:2], depth_min_m, depth_max_m)
        for side, rect in (("left", lr), ("right", rr)):
            fg = grabcut_rect(img, rect, iterations)
            n_fg[side] += int(fg.sum())
            pools[side].append(hsv[fg & ok])
    ranges = {}
    for side, parts in pools.items():
        px = np.concatenate(parts)
        if len(px) < 20:
            why = (f"GrabCut found {n_fg[side]} foreground pixels but only {len(px)} with depth in "
                   f"[{depth_min_m}, {depth_max_m}] m") if n_fg[side] >= 20 else \
                f"GrabCut found almost no foreground ({n_fg[side]} pixels)"
            raise ConfigError(f"{why} in the {side}-glove rectangles: check --{side} X,Y,W,H covers the glove")
        ranges[side] = HSVRange.from_pixels(px, lo_pct, hi_pct)
    chroma, narrowed = _rect_chroma(images, depths, left_rects, right_rects, pools, ranges,
                                    depth_min_m, depth_max_m)
    prov = {"method": "grabcut-rect", "tool_version": __version__,
            "rectangles": {"left": [list(map(int, r)) for r in left_rects],
                           "right": [list(map(int, r)) for r in right_rects]},
            "percentiles": [lo_pct, hi_pct], "grabcut_iterations": iterations,
            "narrowed_against_lookalikes": narrowed}
    prov.update(provenance or {})
    return ColourModel(ranges["left"], ranges["right"], prov, (chroma["left"], chroma["right"]))


#: look-alike blobs count from this fraction of the image area (a glove's smallest blob, as
#: ProposalParams.min_area_frac)
_LOOKALIKE_MIN_FRAC = 0.002


def _rect_chroma(images, depths, left_rects, right_rects, pools, ranges, depth_min_m, depth_max_m):
    """Each glove's :func:`seeded_chroma` against the blobs outside both rectangles (grown by
    a quarter of their size) that pass its :func:`chroma_range` on the seed images; and the
    sides where those blobs narrowed it."""
    neg: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    for img, dep, lr, rr in zip(images, depths, left_rects, right_rects, strict=True):
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        h, w = img.shape[:2]
        ok = valid_depth(dep, (h, w), depth_min_m, depth_max_m)
        inside = np.zeros((h, w), bool)
        for x, y, rw, rh in (lr, rr):
            px, py = rw // 4 + 4, rh // 4 + 4
            inside[max(0, y - py):y + rh + py, max(0, x - px):x + rw + px] = True
        for side in neg:
            neg[side].append(other_blob_pixels(hsv, chroma_range(ranges[side]), inside, ok,
                                               _LOOKALIKE_MIN_FRAC * h * w))
    out, narrowed = {}, []
    for side, r in ranges.items():
        out[side] = seeded_chroma(r, np.concatenate(pools[side]), np.concatenate(neg[side]))
        if out[side] != chroma_range(r):
            narrowed.append(side)
    return out, narrowed


def seeded_chroma(r: HSVRange, pos: np.ndarray, neg: np.ndarray) -> HSVRange:
    """The chroma range a ``colour="chroma"`` labelling tests for the glove of box ``r``:
    :func:`chroma_range`, narrowed (:func:`narrow_against`) against the other blobs' pixels
    ``neg`` where they would pass it. The S floor may rise in steps of 5 up to the glove
    pixels' median S (a wooden table of an orange glove's hue, duller: the seed pixels may
    hold some of it, so the box's floor can be too low; the 85 % bound on the glove pixels
    kept still holds), the V floor back to the box's (no higher: brightness is not the
    glove's)."""
    c = chroma_range(r)
    pos = np.asarray(pos).reshape(-1, 3)
    top = int(np.median(pos[:, 1])) if len(pos) else r.s_lo
    v_cands = [c.v_lo, r.v_lo]

    def search(s_cands) -> HSVRange:
        floors = [(sl, vl) for sl in sorted(set(s_cands)) for vl in v_cands if (sl, vl) != (c.s_lo, c.v_lo)]
        return narrow_against(c, pos, neg, floors=floors)

    # steps of 10, then 5 either side of the best (the same as steps of 5, in fewer searches
    # where the objective has one peak)
    coarse = search([c.s_lo, r.s_lo, *range(c.s_lo + 10, max(c.s_lo + 10, top), 10)])
    if coarse.s_lo == c.s_lo:
        return coarse
    return search([coarse.s_lo - 5, coarse.s_lo, coarse.s_lo + 5])


@dataclass(frozen=True)
class ProposalParams:
    """Knobs of the automatic glove-colour proposal (HSV units, pixels of the colour image)."""

    chroma_min: int = 60  #: minimum chroma S*V/255 of candidate glove pixels (0..255)
    glove_chroma_min: float = 75.0  #: minimum mean chroma of a glove blob (skin and clothes are ~60-70)
    min_separation: float = 20.0  #: minimum hue distance of the two gloves (OpenCV units, 20 = 40 deg)
    peak_halfwidth: int = 8  #: hue half-width of the window around a peak for component search
    min_area_frac: float = 0.002  #: smallest glove blob as a fraction of the image area
    max_peaks: int = 6  #: hue peaks examined
    hand_area_m2: tuple[float, float] = (0.0005, 0.06)  #: plausible metric area of a glove blob, m^2
    blob_rim_px: int = 2  #: range pixels: the blob grown (> 0) or shrunk (< 0) by this many pixels
    pixel_chroma_frac: float = 0.5  #: range pixels need chroma >= this x chroma_min
    frames: int = 8  #: frames used (the first N given; ingest samples them over the first 5-10 s)
    lo_pct: float = 1.0  #: range fit: lower percentile of the blob pixels
    sv_margin: int = 10  #: range fit: S/V margin, HSV units
    grabcut_frames: int = 3  #: of those, frames whose blob pixels give the ranges (GrabCut-refined if on)


@dataclass(frozen=True)
class _Candidate:
    hue: float
    area: float  # mean area of the largest blob over the frames where it is present, pixels
    chroma: float  # mean chroma S*V/255 of those blobs (0..255)
    centroids_x: tuple  # per frame: mean column of the blob (pixels) or None
    rects: tuple  # per frame: (x, y, w, h) of the largest blob or None
    motion: float  # 1 - mean IoU of the blob between consecutive frames (0 = static)
    presence: float  # fraction of frames with a blob
    blobs: tuple = field(default=(), compare=False, repr=False)  # per frame: HxW bool mask or None
    lookalikes: tuple = field(default=(), compare=False, repr=False)  # per frame: static blobs' masks
    solidity: float = 0.8  # median over the frames of the blob's area / its convex hull's

    @property
    def score(self) -> float:
        # chroma dominates: skin, shirts and tables can be large but are far less chromatic
        # than dyed gloves; sqrt(area) still prefers a hand-sized blob to a speck. Hands move
        # and coloured furniture does not: a static blob counts a fifth, so a box more saturated
        # than the glove (chroma up to 1.5x, squared 2.3x) still loses to the moving glove.
        # A hand has fingers and a thumb: its blob fills 60-90 % of its convex hull, a ball or
        # a box 95-100 %, which counts down to 0.3
        shape = float(np.clip((_SOLID_MAX - self.solidity) / _SOLID_SPAN, 0.3, 1.0))
        return self.chroma ** 2 * np.sqrt(self.area) * (0.2 + 1.6 * min(self.motion, 0.5)) * self.presence * shape


#: the score's shape factor: 1 up to solidity _SOLID_MAX - _SOLID_SPAN (0.90), 0.3 from 0.956
_SOLID_MAX, _SOLID_SPAN = 0.98, 0.08


def _solidity(blob: np.ndarray, rect: Rect) -> float:
    """Area of the largest outer contour of ``blob`` (HxW bool, False outside ``rect``) over
    its convex hull's (1 for a convex blob)."""
    x, y, w, h = rect
    cnts, _ = cv2.findContours(np.ascontiguousarray(blob[y:y + h, x:x + w]).view(np.uint8), cv2.RETR_EXTERNAL,
                               cv2.CHAIN_APPROX_SIMPLE)
    if not cnts:
        return 1.0
    c = max(cnts, key=cv2.contourArea)
    hull = cv2.contourArea(cv2.convexHull(c))
    return float(cv2.contourArea(c) / hull) if hull > 0 else 1.0


def _chroma_ok(hsv: np.ndarray, chroma_min: int) -> np.ndarray:
    return hsv[..., 1].astype(np.uint16) * hsv[..., 2] >= chroma_min * 255


def _hue_histogram(hsvs: Sequence[np.ndarray], sels: Sequence[np.ndarray]) -> np.ndarray:
    """Smoothed 180-bin histogram of the hues of the selected (bool HxW) pixels."""
    hist = np.zeros(180, np.float64)
    for hsv, sel in zip(hsvs, sels, strict=True):
        hist += np.bincount(hsv[..., 0][sel], minlength=180)[:180]
    return _smooth_circular(hist)


def _hue_mask_u8(hue: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """``HSVRange(lo, hi, 0, 255, 0, 255).mask_u8`` from the hue channel alone (HxW uint8)."""
    if lo <= hi:
        return cv2.inRange(hue, lo, hi)
    return cv2.bitwise_or(cv2.inRange(hue, lo, 179), cv2.inRange(hue, 0, hi))


def _smooth_circular(hist: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    """Gaussian smoothing of a 180-bin hue histogram on the circle (a red peak at 179/0 stays one)."""
    k = np.exp(-0.5 * (np.arange(-6, 7) / sigma) ** 2)
    padded = np.concatenate([hist[-6:], hist, hist[:6]])
    return np.convolve(padded, k / k.sum(), mode="valid")


#: neighbouring pixels whose depths differ by more than this (metres) lie on different surfaces
DEPTH_EDGE_M = 0.04


def depth_edges(depth: np.ndarray, jump_m: float = DEPTH_EDGE_M) -> np.ndarray:
    """HxW bool: both pixels of every horizontal or vertical neighbour pair whose depths
    (metres) differ by more than ``jump_m`` (a 2-px line along each depth discontinuity, which
    8-connected blobs cannot cross). NaN depth is never an edge (holes inside a glove)."""
    d = np.asarray(depth, np.float32)
    out = np.zeros(d.shape, bool)
    with np.errstate(invalid="ignore"):
        jx = np.abs(d[:, 1:] - d[:, :-1]) > jump_m
        jy = np.abs(d[1:] - d[:-1]) > jump_m
    out[:, 1:] |= jx
    out[:, :-1] |= jx
    out[1:] |= jy
    out[:-1] |= jy
    return out


def _glove_components(mask_u8: np.ndarray, depth: np.ndarray | None, focal_px: tuple[float, float] | None,
                      area_m2: tuple[float, float], min_px: float, ksize: int = 5,
                      most: int = 4, edges: np.ndarray | None = None) -> list[tuple[int, tuple, float, np.ndarray]]:
    """The (up to ``most``) largest blobs whose metric area (from depth and focal lengths) is
    hand-sized, largest first, each as (pixels, rect, centroid column, HxW bool mask).

    Without depth or focal lengths any blob counts. Blur and components run in the mask's
    bounding box (+ the blur radius), which gives the full-frame result (outside it all is 0).
    """
    win = masks.nonzero_window(mask_u8, ksize // 2)
    if win is None:
        return []
    m, (x0, y0, x1, y1) = win
    out = []
    blurred = masks.median_blur(m, ksize)
    if depth is not None:
        # a glove is one surface: cut the blob where the depth jumps (a glove resting on a
        # table of its hue, a sleeve behind it), so the blob is the glove's alone
        blurred = blurred.copy()
        # ``edges``: depth_edges of the whole frame, when the caller has them (the same pixels
        # but at the window's border, where the window's own cannot see the outside neighbour)
        blurred[edges[y0:y1, x0:x1] if edges is not None else depth_edges(depth[y0:y1, x0:x1])] = 0
    for comp in masks.components(blurred, min_px):
        x, y, w, h = comp.box
        x, y = x + x0, y + y0
        if depth is not None and focal_px is not None:
            z = depth[y:y + h, x:x + w][comp.mask]
            z = z[np.isfinite(z)]
            if len(z) == 0:
                continue
            # each pixel covers (z/fx) x (z/fy) m^2 at its depth
            a_m2 = float(np.median(z)) ** 2 * comp.area / (focal_px[0] * focal_px[1])
            if not area_m2[0] <= a_m2 <= area_m2[1]:
                continue
        blob = np.zeros(mask_u8.shape, bool)
        blob[y:y + h, x:x + w] = comp.mask
        out.append((comp.area, (x, y, w, h), comp.centroid[0] + x0, blob))
        if len(out) == most:
            break
    return out


#: a blob is static when it overlaps (IoU) a blob of the same hue this much in at least
#: _STATIC_FRAC of the other proposal frames (which span seconds: a hand moves in between)
_STATIC_IOU, _STATIC_FRAC = 0.6, 0.5


def _iou_bound(a1: int, r1: Rect, a2: int, r2: Rect) -> float:
    """An upper bound of two blobs' IoU from their pixel counts and rectangles (the overlap is
    at most the rectangles', the union at least the larger blob): skips most exact IoUs."""
    ix = min(r1[0] + r1[2], r2[0] + r2[2]) - max(r1[0], r2[0])
    iy = min(r1[1] + r1[3], r2[1] + r2[3]) - max(r1[1], r2[1])
    if ix <= 0 or iy <= 0:
        return 0.0
    return min(ix * iy, a1, a2) / max(a1, a2, 1)


def _static_flags(comps: list[list[tuple]]) -> list[list[bool]]:
    """Per frame and blob of :func:`_glove_components`: whether it is static (a look-alike
    object: the same pixels in most other frames)."""
    out = []
    for i, frame in enumerate(comps):
        others = [f for j, f in enumerate(comps) if j != i and f]
        flags = []
        for a, r, _, blob in frame:
            hits = sum(any(_iou_bound(a, r, a2, r2) >= _STATIC_IOU and _box_iou((r, blob), (r2, b2)) >= _STATIC_IOU
                           for a2, r2, _, b2 in f) for f in others)
            flags.append(bool(others) and hits >= _STATIC_FRAC * len(others))
        out.append(flags)
    return out


def propose_model(images: Sequence[np.ndarray], depths: Sequence[np.ndarray | None] | None = None, *,
                  params: ProposalParams = ProposalParams(), left_hue: float | None = None,
                  swap: bool = False, source: str | os.PathLike | None = None,
                  depth_min_m: float = DEPTH_MIN_M, depth_max_m: float = DEPTH_MAX_M,
                  grabcut: bool = False, focal_px: tuple[float, float] | None = None) -> ColourModel:
    """Find the two glove colours without user input (see docs/adr/0003-auto-labelling.md).

    1. Hue histogram of chromatic pixels (S*V/255 >= ``chroma_min``) with valid depth on
       the first frames.
    2. For each hue peak, the largest connected blob of its pixels that is hand-sized
       (metric area in ``hand_area_m2``, from depth and ``focal_px`` = (fx, fy) in pixels;
       skipped without them, e.g. a coloured board is too big); the peak's score is
       mean chroma squared times sqrt(blob area), so a dyed glove beats larger but duller
       skin, shirts and furniture, and a hand-sized blob beats scattered specks. The two
       best peaks at least ``min_separation`` apart are the gloves.
    3. The ranges come from the blob pixels (chroma >= half the threshold, hue within 25)
       of the first ``grabcut_frames`` frames, as for seeding. ``grabcut=True`` first runs
       GrabCut on the padded blob rectangles: slower and lower F1 with the default
       labelling in tools/bench/bench_ingest_f1.py (docs/ingest.md), so it is off.
    4. LEFT vs RIGHT: the camera faces the person, so the person's LEFT hand appears on the
       image's RIGHT: the blob further right on average over the frames showing both (hands
       cross at times) is LEFT (label 1). ``left_hue``
       (OpenCV hue) picks the glove nearest to it as LEFT instead; ``swap`` exchanges them.

    Raises :class:`InputError` naming ``source`` when two distinct gloves are not found.
    """
    imgs = list(images)[: params.frames]
    if not imgs:
        raise InputError(source, "no frames to propose glove colours from")
    deps = list(depths)[: params.frames] if depths is not None else [None] * len(imgs)
    # the per-frame work (cv2 and numpy, which release the GIL) runs on both cores
    with ThreadPoolExecutor(min(2, len(imgs)), thread_name_prefix="propose") as pool:
        return _propose(imgs, deps, pool, params, left_hue, swap, source, depth_min_m, depth_max_m, grabcut,
                        focal_px)


def _frame_prep(im: np.ndarray, d: np.ndarray | None, chroma_min: int, depth_min_m: float, depth_max_m: float):
    """(HSV, valid-depth mask, chromatic valid pixels as bool and as 0/255, hue channel) of one frame."""
    hsv = cv2.cvtColor(im, cv2.COLOR_RGB2HSV)
    ok = valid_depth(d, im.shape[:2], depth_min_m, depth_max_m)
    sel = ok & _chroma_ok(hsv, chroma_min)
    return hsv, ok, sel, sel.view(np.uint8) * np.uint8(255), cv2.extractChannel(hsv, 0)


def _propose(imgs, deps, pool, params: ProposalParams, left_hue, swap, source, depth_min_m, depth_max_m,
             grabcut, focal_px) -> ColourModel:
    """:func:`propose_model`'s steps on the frames (``pool`` runs the per-frame work)."""
    prep = list(pool.map(lambda a: _frame_prep(a[0], a[1], params.chroma_min, depth_min_m, depth_max_m),
                         zip(imgs, deps, strict=True)))
    hsvs, oks, sels, goods, hues = (list(x) for x in zip(*prep, strict=True))
    # 1. chromatic pixels with valid depth, once per frame (not once per hue peak)
    hist = _hue_histogram(hsvs, sels)
    min_area = params.min_area_frac * imgs[0].shape[0] * imgs[0].shape[1]
    # 2. a candidate glove per hue peak, the two best far enough apart
    # the depth jumps once per frame, not once per hue peak
    edges = list(pool.map(lambda d: depth_edges(d) if d is not None else None, deps))
    cands = _candidates(hist, hsvs, hues, goods, deps, pool, params, focal_px, min_area, edges)
    chosen = _two_gloves(cands, params, source, len(imgs), min_area)
    # 4. which is LEFT; 3. each glove's range from its blob pixels, narrowed against the
    # other blobs that would pass it
    chosen, rule = _left_then_right(chosen, left_hue, swap)
    ranges = [_blob_range(c, imgs, hsvs, oks, params, grabcut) for c in chosen]
    chroma = tuple(seeded_chroma(r, _in_box(r, _blob_pixels(c, hsvs, oks)), _other_pixels(c, r, hsvs, oks, min_area))
                   for c, r in zip(chosen, ranges, strict=True))
    prov = {"method": "auto", "tool_version": __version__, "frames_used": len(imgs),
            "hues": {"left": chosen[0].hue, "right": chosen[1].hue},
            "blob_rects_first_frame": {"left": chosen[0].rects[0], "right": chosen[1].rects[0]},
            "left_right_rule": rule, "grabcut": grabcut, "swap": swap,
            "left_hue_option": left_hue,
            "narrowed_against_lookalikes": [side for side, r, c in zip(("left", "right"), ranges, chroma, strict=True)
                                            if c != chroma_range(r)]}
    return ColourModel(ranges[0], ranges[1], prov, chroma)


#: near peaks examined beyond the max_peaks distinct ones (one per glove, and one spare)
_NEAR_PEAKS = 3


def _candidates(hist, hsvs, hues, goods, deps, pool, params: ProposalParams, focal_px,
                min_area: float, edges=None) -> list[_Candidate]:
    """The glove candidates of the hue peaks, highest first: up to ``max_peaks`` at least
    ``min_separation / 2`` from each other, and up to _NEAR_PEAKS nearer ones (a look-alike
    object's hue sits 5-15 units from its glove's, and it must not hide the glove's own peak;
    each candidate costs a blob search on every proposal frame)."""
    cands: list[_Candidate] = []
    n_far = n_near = 0
    for pk in _hue_peaks(hist):
        if n_far >= params.max_peaks:
            break
        # within half the window of a candidate's peak it is the same colour
        if any(hue_distance(pk, c.hue) < params.peak_halfwidth / 2 for c in cands):
            continue
        near = any(hue_distance(pk, c.hue) < params.min_separation / 2 for c in cands)
        if near and n_near >= _NEAR_PEAKS:
            continue
        cand = _peak_candidate(pk, hsvs, hues, goods, deps, pool, params, focal_px, min_area, edges)
        if cand is not None:
            cands.append(cand)
            n_near, n_far = n_near + near, n_far + (not near)
    return cands


def _in_box(r: HSVRange, px: np.ndarray) -> np.ndarray:
    """The Nx3 HSV pixels inside ``r``: a blob's pixels that its range fit kept (skin or a
    table the blob touches, which the fit left out, are not the glove's)."""
    return px[r.mask(px[None])[0]] if len(px) else px


def _blob_pixels(c: _Candidate, hsvs, oks) -> np.ndarray:
    """Nx3 HSV pixels of candidate ``c``'s blobs (valid depth) over the proposal frames."""
    out = [np.zeros((0, 3), np.uint8)]
    for hsv, ok, b, r in zip(hsvs, oks, c.blobs, c.rects, strict=True):
        if b is not None:
            x, y, w, h = r  # the blob is False outside its rectangle
            out.append(hsv[y:y + h, x:x + w][b[y:y + h, x:x + w] & ok[y:y + h, x:x + w]])
    return np.concatenate(out)


def _other_pixels(c: _Candidate, r: HSVRange, hsvs, oks, min_area: float, n_frames: int = 4) -> np.ndarray:
    """Nx3 HSV pixels of the other blobs passing ``r``'s :func:`chroma_range` in the first
    ``n_frames`` frames where ``c``'s blob was found (outside it, grown by 8 px): look-alikes,
    sleeves, skin. (A static object shows in each of them; four frames cost half of eight.)"""
    test = chroma_range(r)
    out = [np.zeros((0, 3), np.uint8)]
    for hsv, ok, b in zip(hsvs, oks, c.blobs, strict=True):
        if b is not None and len(out) <= n_frames:
            out.append(other_blob_pixels(hsv, test, masks.grow(b, 8), ok, min_area))
    return np.concatenate(out)


def _hue_peaks(hist: np.ndarray) -> list[int]:
    """Local maxima of the circular 180-bin histogram, highest first."""
    peaks = [i for i in range(180) if hist[i] > 0 and hist[i] >= hist[i - 1] and hist[i] >= hist[(i + 1) % 180]]
    peaks.sort(key=lambda i: -hist[i])
    return peaks


def _peak_candidate(pk: int, hsvs, hues, goods, deps, pool, params: ProposalParams, focal_px,
                    min_area: float, edges=None) -> _Candidate | None:
    """The glove candidate of hue peak ``pk``: per frame, the largest hand-sized blob of the
    chromatic pixels within ``peak_halfwidth`` of it that is not static (a blob in the same
    place in most frames: a look-alike object), else the largest; None when it has none or is
    too dull. The static blobs are kept (``lookalikes``) to narrow the range against."""
    lo, hi = (pk - params.peak_halfwidth) % 180, (pk + params.peak_halfwidth) % 180

    def components(a):
        hue, good, dep, edge = a
        return _glove_components(cv2.bitwise_and(_hue_mask_u8(hue, lo, hi), good), dep, focal_px,
                                 params.hand_area_m2, min_area, edges=edge)

    edges = edges if edges is not None else [None] * len(deps)
    comps = list(pool.map(components, zip(hues, goods, deps, edges, strict=True)))
    static = _static_flags(comps)
    areas, chromas, rects, cxs, ious, prev, blobs, looks, sols = [], [], [], [], [], None, [], [], []
    for hsv, frame, flags in zip(hsvs, comps, static, strict=True):
        moving = [c for c, f in zip(frame, flags, strict=True) if not f]
        pick = (moving or frame or [None])[0]
        looks.append(tuple(c[3] for c, f in zip(frame, flags, strict=True) if f and c is not pick))
        rects.append(pick[1] if pick else None)
        cxs.append(pick[2] if pick else None)
        blobs.append(pick[3] if pick else None)
        if pick is None:
            continue
        a, r, _, blob = pick
        areas.append(a)
        sols.append(_solidity(blob, r))
        # the blob is False outside its rectangle: the same pixels, in the same order
        x, y, w, h = r
        box, inner = hsv[y:y + h, x:x + w], blob[y:y + h, x:x + w]
        chromas.append(float((box[..., 1][inner].astype(np.float64) * box[..., 2][inner]).mean() / 255.0))
        if prev is not None:
            ious.append(_box_iou(prev, (r, blob)))
        prev = r, blob
    if not areas or np.mean(chromas) < params.glove_chroma_min:
        return None
    motion = 1.0 - float(np.mean(ious)) if ious else 0.5
    return _Candidate(float(pk), float(np.mean(areas)), float(np.mean(chromas)), tuple(cxs), tuple(rects), motion,
                      len(areas) / len(hsvs), tuple(blobs), tuple(looks), float(np.median(sols)))


def _box_iou(a: tuple[Rect, np.ndarray], b: tuple[Rect, np.ndarray]) -> float:
    """IoU of two HxW bool blobs, each False outside its rectangle: counted in their union box."""
    (ax, ay, aw, ah), am = a
    (bx, by, bw, bh), bm = b
    x0, y0 = min(ax, bx), min(ay, by)
    x1, y1 = max(ax + aw, bx + bw), max(ay + ah, by + bh)
    u, v = am[y0:y1, x0:x1], bm[y0:y1, x0:x1]
    return np.count_nonzero(u & v) / max(1, np.count_nonzero(u | v))


def _two_gloves(cands: list[_Candidate], params: ProposalParams, source, n_frames: int,
                min_area: float) -> list[_Candidate]:
    """The two best-scoring candidates at least ``min_separation`` apart; InputError without two."""
    chosen: list[_Candidate] = []
    for c in sorted(cands, key=lambda c: -c.score):
        if all(hue_distance(c.hue, o.hue) >= params.min_separation for o in chosen):
            chosen.append(c)
        if len(chosen) == 2:
            return chosen
    found = ", ".join(f"hue {c.hue:.0f}" for c in chosen) or "none"
    raise InputError(source, f"cannot find two distinct glove colours in the first {n_frames} frame(s) "
                             f"(chromatic blobs of at least {int(min_area)} px found: {found}); "
                             "give --left/--right rectangles or --model")


def _left_then_right(chosen: list[_Candidate], left_hue: float | None, swap: bool) -> tuple[list[_Candidate], str]:
    """(LEFT, RIGHT) glove and the rule that decided (see :func:`propose_model`, step 4)."""
    if left_hue is not None:
        chosen = sorted(chosen, key=lambda c: hue_distance(c.hue, left_hue))
        rule = f"glove hue nearest --left-hue {left_hue:g} is LEFT"
    else:
        # hands cross and overlap at times: decide by the mean column difference over all
        # frames that show both blobs, not by a single frame
        a, b = chosen
        both = [(xa, xb) for xa, xb in zip(a.centroids_x, b.centroids_x, strict=True)
                if xa is not None and xb is not None]
        if both:
            a_right = float(np.mean([xa - xb for xa, xb in both])) > 0
        else:
            a_right = np.mean([x for x in a.centroids_x if x is not None]) > \
                np.mean([x for x in b.centroids_x if x is not None])
        chosen = [a, b] if a_right else [b, a]
        rule = ("blob further right in the image (mean over the proposal frames) is the person's LEFT "
                "hand (camera faces the person)")
    if swap:
        chosen = chosen[::-1]
        rule += "; swapped by --swap"
    return chosen, rule


def _blob_range(c: _Candidate, imgs, hsvs, oks, params: ProposalParams, grabcut: bool) -> HSVRange:
    """The HSV range of candidate ``c`` from its blob pixels (grown by ``blob_rim_px``, or
    GrabCut-refined) in the first ``grabcut_frames`` frames that show it."""
    px = []
    n_gc = 0
    for img, hsv, ok, r, blob in zip(imgs, hsvs, oks, c.rects, c.blobs, strict=True):
        if r is None or n_gc >= params.grabcut_frames:
            continue
        n_gc += 1
        x, y, w, h = r
        if grabcut:
            pad = max(4, int(0.15 * max(w, h)))
            fg = grabcut_rect(img, (x - pad, y - pad, w + 2 * pad, h + 2 * pad))
            win = (slice(None), slice(None))
        else:
            # the grown blob lies in its rectangle + the rim, and so does everything the
            # rim's dilation (or erosion) reads: the same pixels, in the same order
            rim = abs(params.blob_rim_px)
            H, W = blob.shape
            win = (slice(max(0, y - rim), min(H, y + h + rim)), slice(max(0, x - rim), min(W, x + w + rim)))
            fg = masks.grow(np.ascontiguousarray(blob[win]), params.blob_rim_px)
        box = hsv[win]
        near = HSVRange((round(c.hue) - 25) % 180, (round(c.hue) + 25) % 180, 0, 255, 0, 255).mask(box)
        sel = fg & ok[win] & near & _chroma_ok(box, int(params.chroma_min * params.pixel_chroma_frac))
        px.append(box[sel])
    return HSVRange.from_pixels(np.concatenate(px), lo_pct=params.lo_pct, hi_pct=100 - params.lo_pct,
                                sv_margin=params.sv_margin)
