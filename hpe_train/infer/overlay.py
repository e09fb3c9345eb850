"""The demo's picture (thesis Figure 22): per frame a grid of 320x240 panels

    segmentation map | depth
    96x96 crop       | joints and skeleton on the depth image
    (and, when the input has colour, a third column: colour with the skeleton | frame info)

written as an H.264 MP4 through PyAV (:class:`OverlayWriter`) and as PNG stills
(:func:`write_png`). Images are uint8 RGB.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

PANEL = (320, 240)  # (width, height) of one panel, pixels
#: MSRA order: wrist 0; index 1-4, middle 5-8, ring 9-12, little 13-16, thumb 17-20.
FINGERS = ((1, 2, 3, 4), (5, 6, 7, 8), (9, 10, 11, 12), (13, 14, 15, 16), (17, 18, 19, 20))
FINGER_RGB = ((255, 60, 60), (255, 200, 0), (60, 220, 60), (0, 170, 255), (220, 80, 255))
LABEL_RGB = {1: (40, 220, 40), 2: (230, 40, 230)}  # left green, right magenta (the glove colours)


def depth_gray(depth_m: np.ndarray) -> np.ndarray:
    """HxW uint8: near bright, far dark, over the frame's 2-98 % valid depth; invalid black."""
    d = np.asarray(depth_m, np.float32)
    ok = np.isfinite(d) & (d > 0)
    out = np.zeros(d.shape, np.uint8)
    if ok.any():
        lo, hi = np.percentile(d[ok], (2, 98))
        t = np.clip((hi - d[ok]) / max(hi - lo, 1e-6), 0, 1)
        out[ok] = (40 + 215 * t).astype(np.uint8)
    return out


def depth_panel(depth_m: np.ndarray) -> np.ndarray:
    """Colour-mapped depth (turbo), invalid black, at panel size."""
    import cv2

    g = depth_gray(depth_m)
    rgb = cv2.applyColorMap(g, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    rgb[g == 0] = 0
    return _fit(rgb)


def seg_panel(depth_m: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Gray depth with the left / right hand pixels tinted, at panel size."""
    g = depth_gray(depth_m)
    rgb = np.repeat((g // 2)[..., None], 3, axis=2)
    for k, c in LABEL_RGB.items():
        m = labels == k
        rgb[m] = (0.35 * rgb[m] + 0.65 * np.array(c)).astype(np.uint8)
    return _fit(rgb)


def crop_panel(crop: np.ndarray | None, caption: str = "") -> np.ndarray:
    """The 96x96 network input ([-1, 1], near dark) scaled to 240x240 in a panel."""
    import cv2

    out = np.zeros((PANEL[1], PANEL[0], 3), np.uint8)
    if crop is not None:
        g = ((1.0 - np.clip(crop, -1, 1)) * 127.5).astype(np.uint8)
        big = cv2.resize(g, (PANEL[1], PANEL[1]), interpolation=cv2.INTER_NEAREST)
        x0 = (PANEL[0] - PANEL[1]) // 2
        out[:, x0:x0 + PANEL[1]] = big[..., None]
    _text(out, caption or ("96x96 crop" if crop is not None else "no crop"), (6, 16))
    return out


def draw_skeleton(img: np.ndarray, joints_px: np.ndarray, scale: float, tag: str) -> None:
    """Draw one hand's bones and joints (pixels at the input's resolution, times ``scale``)."""
    import cv2

    p = [(int(round(u * scale)), int(round(v * scale))) for u, v in np.asarray(joints_px)]
    for f, c in zip(FINGERS, FINGER_RGB, strict=True):
        chain = (0,) + f
        for a, b in zip(chain[:-1], chain[1:], strict=True):
            cv2.line(img, p[a], p[b], c, 2, cv2.LINE_AA)
        for j in f:
            cv2.circle(img, p[j], 3, c, -1, cv2.LINE_AA)
    cv2.circle(img, p[0], 4, (255, 255, 255), -1, cv2.LINE_AA)
    _text(img, tag, (p[0][0] + 6, p[0][1] + 14))


def joints_panel(base_rgb: np.ndarray, hands: list, width: int) -> np.ndarray:
    """``base_rgb`` (any size, fitted to the panel) with every hand's skeleton."""
    img = _fit(base_rgb)
    s = PANEL[0] / width
    for h in hands:
        draw_skeleton(img, h.joints_px, s, "L" if h.hand == "left" else "R")
    return img


def info_panel(lines: list[str]) -> np.ndarray:
    out = np.full((PANEL[1], PANEL[0], 3), 24, np.uint8)
    for i, ln in enumerate(lines[:12]):
        _text(out, ln, (8, 20 + 18 * i))
    return out


def compose(depth_m: np.ndarray, result, color: np.ndarray | None, info: list[str]) -> np.ndarray:
    """The full grid for one frame (see the module doc), uint8 RGB."""
    w = depth_m.shape[1]
    g = depth_gray(depth_m)
    crop_caption = "96x96 crop" + (f" ({result.hands[0].hand}, mirrored)" if result.hands
                                   and result.hands[0].hand == "left" else "")
    seg = seg_panel(depth_m, result.labels)
    _text(seg, "segmentation", (6, 16))
    dep = depth_panel(depth_m)
    _text(dep, "depth", (6, 16))
    joints = joints_panel(np.repeat(g[..., None], 3, axis=2), result.hands, w)
    _text(joints, "joints", (6, 16))
    rows = [[seg, dep], [crop_panel(result.crop, crop_caption), joints]]
    if color is not None:
        col = joints_panel(color, result.hands, color.shape[1])
        _text(col, "colour", (6, 16))
        rows[0].append(col)
        rows[1].append(info_panel(info))
    else:
        for i, ln in enumerate(info[:3]):
            _text(rows[0][0], ln, (6, 210 + 14 * i))
    return np.vstack([np.hstack(r) for r in rows])


def _fit(rgb: np.ndarray) -> np.ndarray:
    import cv2

    if rgb.shape[1] == PANEL[0] and rgb.shape[0] == PANEL[1]:
        return np.ascontiguousarray(rgb)
    return cv2.resize(np.ascontiguousarray(rgb), PANEL, interpolation=cv2.INTER_AREA)


def _text(img: np.ndarray, s: str, org: tuple[int, int]) -> None:
    import cv2

    cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write an RGB image as PNG, atomically."""
    import cv2

    from glovelabel.atomic import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1])):
            raise OSError(f"cannot write {path}")


class OverlayWriter:
    """H.264 (yuv420p) MP4 of RGB frames through PyAV, written to ``<path>.partial`` and renamed
    by :meth:`close`; frame size fixed by the first frame (even sizes)."""

    def __init__(self, path: str | os.PathLike, fps: float = 30.0):
        import av

        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self._c = av.open(str(self.partial), "w", format="mp4")
        self._fps = Fraction(round(float(fps) * 1000), 1000) if fps > 0 else Fraction(30)
        self._s = None
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        import av

        if self._s is None:
            self._s = self._c.add_stream("libx264", rate=self._fps)
            self._s.height, self._s.width = rgb.shape[:2]
            self._s.pix_fmt = "yuv420p"
            self._s.options = {"crf": "23", "preset": "veryfast"}
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        for pkt in self._s.encode(frame):
            self._c.mux(pkt)
        self.frames += 1

    def close(self) -> None:
        if self._c is None:
            return
        if self._s is not None:
            for pkt in self._s.encode():
                self._c.mux(pkt)
        self._c.close()
        self._c = None
        if self.frames:
            os.replace(self.partial, self.path)
        else:
            self.partial.unlink(missing_ok=True)
