"""Drawing a frame for the terminal: the view (colour, depth colormap, labels only, auto vs
edit side by side), the label tint or outline, zoom and pan, the brush cursor, fitted to a grid
of character cells with two pixels per cell (the half-block: top pixel as the foreground colour
of "▀", bottom pixel as its background). numpy and OpenCV only; the Textual widget
(:mod:`glovelabel.review.widgets.frame_view`) turns the canvas into lines of cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from glovelabel.masks import BACKGROUND, LEFT, RIGHT

VIEWS = ("colour", "depth", "labels", "compare")
VIEW_NAMES = {"colour": "colour + labels", "depth": "depth + labels", "labels": "labels only",
              "compare": "auto | edit"}
#: tint per class (RGB): left blue, right orange, as in the ingest previews
TINT = {LEFT: (40, 140, 255), RIGHT: (255, 110, 30)}
_LUT = np.zeros((256, 3), np.uint8)
for _c, _rgb in TINT.items():
    _LUT[_c] = _rgb
ZOOMS = (1, 2, 3, 4, 6, 8)


@dataclass
class ViewOptions:
    """How a frame is drawn: ``view`` (one of :data:`VIEWS`), label ``opacity`` 0..1,
    ``outline`` only, ``zoom`` factor 1..8 and ``centre`` (x, y) image pixels of the zoomed view
    (None: the image centre)."""

    view: str = "colour"
    opacity: float = 0.45
    outline: bool = False
    zoom: int = 1
    centre: tuple[float, float] | None = None


@dataclass(frozen=True)
class Viewport:
    """Where the image lies on the canvas: source window ``x0, y0, w, h`` (image pixels, floats)
    drawn into canvas pixels ``ox, oy, cw, ch`` (canvas = cells wide, 2 x cells high)."""

    x0: float
    y0: float
    w: float
    h: float
    ox: int
    oy: int
    cw: int
    ch: int

    def to_image(self, px: float, py: float) -> tuple[int, int] | None:
        """Canvas pixel -> image pixel (x, y), None outside the drawn image."""
        if not (self.ox <= px < self.ox + self.cw and self.oy <= py < self.oy + self.ch):
            return None
        x = self.x0 + (px - self.ox + 0.5) * self.w / self.cw
        y = self.y0 + (py - self.oy + 0.5) * self.h / self.ch
        return int(x), int(y)

    def to_canvas(self, x: float, y: float) -> tuple[float, float]:
        return self.ox + (x - self.x0) * self.cw / self.w, self.oy + (y - self.y0) * self.ch / self.h

    @property
    def scale(self) -> float:
        """Canvas pixels per image pixel."""
        return self.cw / self.w


def viewport(img_w: int, img_h: int, canvas_w: int, canvas_h: int, zoom: int = 1,
             centre: tuple[float, float] | None = None) -> Viewport:
    """The image (zoomed by ``zoom`` around ``centre``) fitted into a canvas of ``canvas_w`` x
    ``canvas_h`` pixels, aspect kept, centred."""
    zoom = max(1, int(zoom))
    w, h = img_w / zoom, img_h / zoom
    cx, cy = centre if centre is not None else (img_w / 2, img_h / 2)
    x0 = min(max(cx - w / 2, 0.0), img_w - w)
    y0 = min(max(cy - h / 2, 0.0), img_h - h)
    s = min(canvas_w / w, canvas_h / h)
    cw, ch = max(1, int(w * s)), max(1, int(h * s))
    return Viewport(x0, y0, w, h, (canvas_w - cw) // 2, (canvas_h - ch) // 2, cw, ch)


def _crop_resize(a: np.ndarray, vp: Viewport, interp: int) -> np.ndarray:
    x0, y0 = int(vp.x0), int(vp.y0)
    x1, y1 = int(np.ceil(vp.x0 + vp.w)), int(np.ceil(vp.y0 + vp.h))
    return cv2.resize(a[y0:y1, x0:x1], (vp.cw, vp.ch), interpolation=interp)


def depth_colormap(depth: np.ndarray, lo_m: float, hi_m: float) -> np.ndarray:
    """HxW metres (NaN invalid) -> HxWx3 RGB, near = warm (TURBO), invalid black."""
    with np.errstate(invalid="ignore"):
        t = np.clip((depth - lo_m) / max(hi_m - lo_m, 1e-6), 0, 1)
    u8 = (255 - np.nan_to_num(t, nan=1.0) * 255).astype(np.uint8)
    rgb = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)[:, :, ::-1]
    rgb[np.isnan(depth)] = 0
    return np.ascontiguousarray(rgb)


def tint(base: np.ndarray, labels: np.ndarray, opacity: float, outline: bool) -> np.ndarray:
    """``base`` (hxwx3) with the hands tinted at ``opacity`` or, with ``outline``, only their
    1-pixel outlines drawn in the class colours."""
    colours = _LUT[labels]
    if outline:
        edge = cv2.morphologyEx(labels, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
        sel = edge & (labels != BACKGROUND)
        out = base.copy()
        out[sel] = colours[sel]
        return out
    sel = labels != BACKGROUND
    out = base.copy()
    a = float(np.clip(opacity, 0, 1))
    out[sel] = (base[sel] * (1 - a) + colours[sel] * a).astype(np.uint8)
    return out


def _panel(rgb, depth, labels, opts: ViewOptions, vp: Viewport, depth_range: tuple[float, float]) -> np.ndarray:
    small_lab = _crop_resize(labels, vp, cv2.INTER_NEAREST)
    if opts.view == "labels":
        return _LUT[small_lab]
    if opts.view == "depth" or rgb is None:
        depth = depth() if callable(depth) else depth
        base = _crop_resize(depth_colormap(depth, *depth_range), vp, cv2.INTER_NEAREST)
    else:
        base = _crop_resize(rgb, vp, cv2.INTER_AREA)
    return tint(base, small_lab, opts.opacity, opts.outline)


def compose(rgb: np.ndarray | None, depth: np.ndarray, labels: np.ndarray, opts: ViewOptions,
            canvas_w: int, canvas_h: int, auto: np.ndarray | None = None,
            depth_range: tuple[float, float] = (0.15, 1.5)) -> tuple[np.ndarray, Viewport]:
    """The canvas (``canvas_h`` x ``canvas_w`` x 3 RGB; ``canvas_h`` = 2 x cells high) and the
    viewport of the (right-hand, in ``compare``) image. ``depth`` may be a callable giving it
    (read only for the views that show it). ``compare`` draws ``auto`` on the left
    half and ``labels`` on the right half, both over the colour image."""
    canvas = np.zeros((canvas_h, canvas_w, 3), np.uint8)
    H, W = labels.shape
    if opts.view == "compare" and auto is not None:
        half = canvas_w // 2
        vp_l = viewport(W, H, half - 1, canvas_h, opts.zoom, opts.centre)
        vp_r = viewport(W, H, canvas_w - half, canvas_h, opts.zoom, opts.centre)
        side = ViewOptions("colour", opts.opacity, opts.outline, opts.zoom, opts.centre)
        canvas[vp_l.oy:vp_l.oy + vp_l.ch, vp_l.ox:vp_l.ox + vp_l.cw] = _panel(rgb, depth, auto, side, vp_l, depth_range)
        vp = Viewport(vp_r.x0, vp_r.y0, vp_r.w, vp_r.h, vp_r.ox + half, vp_r.oy, vp_r.cw, vp_r.ch)
        canvas[vp.oy:vp.oy + vp.ch, vp.ox:vp.ox + vp.cw] = _panel(rgb, depth, labels, side, vp_r, depth_range)
        canvas[:, half - 1] = 90
        return canvas, vp
    vp = viewport(W, H, canvas_w, canvas_h, opts.zoom, opts.centre)
    canvas[vp.oy:vp.oy + vp.ch, vp.ox:vp.ox + vp.cw] = _panel(rgb, depth, labels, opts, vp, depth_range)
    return canvas, vp


def draw_cursor(canvas: np.ndarray, vp: Viewport, x: int, y: int, radius_px: int, cls: int) -> None:
    """The brush outline (``radius_px`` image pixels at image pixel x, y) onto ``canvas``, in
    place, in the class colour (white for background)."""
    cx, cy = vp.to_canvas(x + 0.5, y + 0.5)
    r = max(1, int(round(radius_px * vp.scale)))
    colour = tuple(int(v) for v in TINT.get(cls, (255, 255, 255)))
    cv2.circle(canvas, (int(cx), int(cy)), r, colour, 1)
    canvas[min(max(int(cy), 0), canvas.shape[0] - 1), min(max(int(cx), 0), canvas.shape[1] - 1)] = 255


def draw_rect(canvas: np.ndarray, vp: Viewport, rect: tuple[int, int, int, int]) -> None:
    """A dragged rectangle (x, y, w, h image pixels) onto ``canvas`` in place, white."""
    x, y, w, h = rect
    a = vp.to_canvas(x, y)
    b = vp.to_canvas(x + w, y + h)
    cv2.rectangle(canvas, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), (255, 255, 255), 1)


def thumbnail(rgb: np.ndarray | None, depth, labels: np.ndarray, canvas_w: int, canvas_h: int,
              depth_range: tuple[float, float] = (0.15, 1.5)) -> np.ndarray:
    """A small colour + labels picture for the filmstrip (canvas pixels, as :func:`compose`;
    ``depth`` an array or a callable giving it)."""
    return compose(rgb, depth, labels, ViewOptions("colour", 0.55), canvas_w, canvas_h,
                   depth_range=depth_range)[0]
