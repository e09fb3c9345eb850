"""Pinhole intrinsics and depth conventions (DESIGN §2).

Image coordinates: origin top-left, i = row (v), j = column (u). Camera space: x right,
y down, z forward, in metres unless a function says millimetres.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

from glovelabel.errors import InputError

#: Valid depth range R_D of §3, metres.
DEPTH_MIN_M = 0.15
DEPTH_MAX_M = 1.5


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels at resolution ``width`` x ``height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K, width: int, height: int) -> "Intrinsics":
        K = np.asarray(K, dtype=float).reshape(3, 3)
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    def scaled(self, alpha: float) -> "Intrinsics":
        """Intrinsics of the image resized by ``alpha`` (§4.1.2: fx, fy, cx, cy all scale)."""
        return Intrinsics(self.fx * alpha, self.fy * alpha, self.cx * alpha, self.cy * alpha,
                          int(round(self.width * alpha)), int(round(self.height * alpha)))

    def resized(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the image resized to ``width`` x ``height`` (per-axis scale)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, int(width), int(height))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]), int(d["height"]))

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def parse(cls, text: str, width: int, height: int) -> "Intrinsics":
        """Parse the CLI form ``"fx,fy,cx,cy"`` (pixels at ``width`` x ``height``)."""
        try:
            fx, fy, cx, cy = (float(v) for v in text.split(","))
        except ValueError:
            raise InputError(None, f"--intrinsics must be fx,fy,cx,cy (four numbers), got {text!r}") from None
        if not all(np.isfinite(v) for v in (fx, fy, cx, cy)):
            raise InputError(None, f"--intrinsics: values must be finite numbers, got {text!r}")
        if fx <= 0 or fy <= 0:
            raise InputError(None, f"--intrinsics: focal lengths must be positive, got {text!r}")
        return cls(fx, fy, cx, cy, int(width), int(height))

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project Nx3 camera points (any unit) to Nx2 pixel coordinates (u = column, v = row)."""
        p = np.asarray(points, dtype=np.float64)
        z = p[..., 2]
        u = self.fx * p[..., 0] / z + self.cx
        v = self.fy * p[..., 1] / z + self.cy
        return np.stack([u, v], axis=-1)

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """HxW depth (any unit, NaN invalid) to HxWx3 camera points in the same unit."""
        h, w = depth.shape
        jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        z = depth.astype(np.float64)
        x = (jj - self.cx) * z / self.fx
        y = (ii - self.cy) * z / self.fy
        return np.stack([x, y, z], axis=-1)


def depth_to_uint16(depth_m: np.ndarray, unit_m: float = 0.001) -> np.ndarray:
    """float32 metres (NaN invalid) to uint16 in ``unit_m`` steps (0 invalid), rounding."""
    d = np.asarray(depth_m, dtype=np.float64) / unit_m
    valid = np.isfinite(d) & (d > 0) & (d < 65535.5)
    out = np.zeros(d.shape, dtype=np.uint16)
    out[valid] = np.rint(d[valid]).astype(np.uint16)
    return out


_NAN_BITS = int(np.array([np.nan], np.float32).view(np.int32)[0])
#: OpenCV's Python binding reads an array of these shapes next to a number as the Scalar
#: itself (cv2.compare(a, 2, ...) then returns a 4x1 result, silently wrong for 4x1 input):
#: callers of cv2 with a scalar operand take another path for them
CV_SCALAR_SHAPES = ((1, 1), (4, 1))


def depth_from_uint16(raw: np.ndarray, unit_m: float = 0.001) -> np.ndarray:
    """uint16 depth in ``unit_m`` steps (0 invalid) to float32 metres with NaN invalid.

    Three OpenCV calls (scale, compare, masked OR of the NaN bit pattern into the zeros):
    the same values bit for bit as numpy's cast + boolean assignment, several times faster
    in a one-off timing, and the GIL released throughout (every reader pays this)."""
    import cv2

    raw = np.asarray(raw)
    if raw.dtype != np.uint16 or raw.ndim != 2 or raw.shape in CV_SCALAR_SHAPES:
        d = raw.astype(np.float32) * np.float32(unit_m)
        d[raw == 0] = np.nan
        return d
    d = cv2.multiply(raw, 1.0, scale=float(np.float32(unit_m)), dtype=cv2.CV_32F)
    bits = d.view(np.int32)
    cv2.bitwise_or(bits, _NAN_BITS, dst=bits, mask=cv2.compare(raw, 0, cv2.CMP_EQ))
    return d


def i420_chroma_planes(chroma: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(U, V), each (H/2) x (W/2), from the chroma rows of an I420 frame (the ``(3H/2) x W``
    array's rows below the H luma rows, or the same bytes flattened): views, no copy."""
    c = chroma.reshape(-1)
    q = (h // 2) * (w // 2)
    return c[:q].reshape(h // 2, w // 2), c[q:].reshape(h // 2, w // 2)


@dataclass(frozen=True, eq=False)
class I420Planes:
    """An I420 frame as its three planes, e.g. views of a decoder's buffers (no copy): ``y`` H x W,
    ``u`` and ``v`` (H/2) x (W/2), uint8. ``shape`` and ``dtype`` are those of the one-array
    layout, ``(3H/2) x W``, so both forms pass the same checks; :func:`i420_planes` reads either."""

    y: np.ndarray
    u: np.ndarray
    v: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.y.shape
        return h * 3 // 2, w

    @property
    def dtype(self):
        return self.y.dtype

    def contiguous(self) -> np.ndarray:
        """The one ``(3H/2) x W`` array (a copy)."""
        h, w = self.y.shape
        out = np.empty((h * 3 // 2, w), np.uint8)
        flat = out.reshape(-1)
        q = (h // 2) * (w // 2)
        flat[:h * w].reshape(h, w)[:] = self.y
        flat[h * w:h * w + q].reshape(h // 2, w // 2)[:] = self.u
        flat[h * w + q:].reshape(h // 2, w // 2)[:] = self.v
        return out


def i420_planes(i420: "np.ndarray | I420Planes") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Y, U, V) of an I420 frame given as one ``(3H/2) x W`` array or as :class:`I420Planes`."""
    if isinstance(i420, I420Planes):
        return i420.y, i420.u, i420.v
    rows, w = i420.shape
    h = rows * 2 // 3
    u, v = i420_chroma_planes(i420[h:], h, w)
    return i420[:h], u, v


def i420_to_rgb(i420: "np.ndarray | I420Planes") -> np.ndarray:
    """HxWx3 uint8 RGB of an I420 frame, one ``(3H/2) x W`` uint8 array or :class:`I420Planes`
    (BT.601 video range; OpenCV's conversion, which releases the GIL)."""
    import cv2

    if isinstance(i420, I420Planes):
        i420 = i420.contiguous()
    return cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)


def i420_box_rgb(i420: "np.ndarray | I420Planes", x: int, y: int, w: int, h: int) -> np.ndarray:
    """The ``w`` x ``h`` box at (``x``, ``y``) of :func:`i420_to_rgb` (all four even, pixels),
    converted from that box's planes alone: the same pixels, since each pixel's RGB depends
    only on its own Y and its 2x2 block's (U, V)."""
    Y, u, v = i420_planes(i420)
    H, W = Y.shape
    if (x | y | w | h) & 1 or x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > W or y + h > H:
        raise ValueError(f"box {x},{y},{w},{h} must be even-aligned inside {W}x{H}")
    cy, cx = slice(y // 2, (y + h) // 2), slice(x // 2, (x + w) // 2)
    return i420_to_rgb(I420Planes(Y[y:y + h, x:x + w], u[cy, cx], v[cy, cx]))
