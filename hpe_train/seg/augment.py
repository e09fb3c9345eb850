"""Paired augmentation of (depth, labels) as in thesis §3.3.1.

One call draws a random rotation, translation and horizontal flip and applies the same
transform to depth and labels: labels nearest-neighbour, depth nearest-neighbour too (bilinear
depth would invent "flying" depths between hand and background), pixels uncovered by the
transform become invalid depth (NaN, i.e. -1 after eq. (1)) and background. A flip swaps the
left (1) and right (2) labels, because a mirrored left hand is a right hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AugmentParams:
    """Ranges of the random transform. Translations are fractions of the image width / height
    (the thesis's [-20, 52] % of width and [-20, 20] % of height); rotation in degrees."""

    rotation_deg: float = 45.0
    translate_x: tuple[float, float] = (-0.20, 0.52)
    translate_y: tuple[float, float] = (-0.20, 0.20)
    flip_prob: float = 0.5

    def to_dict(self) -> dict:
        return {"rotation_deg": self.rotation_deg, "translate_x": list(self.translate_x),
                "translate_y": list(self.translate_y), "flip_prob": self.flip_prob}

    @classmethod
    def from_dict(cls, d: dict) -> "AugmentParams":
        return cls(float(d["rotation_deg"]), tuple(d["translate_x"]), tuple(d["translate_y"]), float(d["flip_prob"]))


@dataclass(frozen=True)
class Transform:
    """One drawn transform: rotation (degrees, counter-clockwise, about the image centre),
    translation (pixels at the image's own resolution, +x right, +y down), flip first."""

    angle_deg: float
    tx_px: float
    ty_px: float
    flip: bool


def draw_transform(rng: np.random.Generator, params: AugmentParams, width: int, height: int) -> Transform:
    """Draw a random :class:`Transform` for an image of ``width`` x ``height`` pixels."""
    return Transform(
        angle_deg=float(rng.uniform(-params.rotation_deg, params.rotation_deg)),
        tx_px=float(rng.uniform(*params.translate_x) * width),
        ty_px=float(rng.uniform(*params.translate_y) * height),
        flip=bool(rng.random() < params.flip_prob),
    )


def swap_hands(labels: np.ndarray) -> np.ndarray:
    """Labels with left (1) and right (2) exchanged."""
    out = labels.copy()
    out[labels == 1] = 2
    out[labels == 2] = 1
    return out


def apply_transform(depth_m: np.ndarray, labels: np.ndarray, t: Transform) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``t`` to HxW float32 depth (metres, NaN invalid) and HxW uint8 labels together."""
    import cv2

    if t.flip:
        depth_m = depth_m[:, ::-1]
        labels = swap_hands(labels[:, ::-1])
    h, w = labels.shape
    m = transform_matrix(t, w, h)
    d = cv2.warpAffine(np.ascontiguousarray(depth_m, dtype=np.float32), m, (w, h), flags=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    lab = cv2.warpAffine(np.ascontiguousarray(labels), m, (w, h), flags=cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return d, lab


def transform_matrix(t: Transform, width: int, height: int) -> np.ndarray:
    """The 2x3 affine matrix (pixels) of ``t``'s rotation and translation (the flip is applied
    to the arrays before it, as in :func:`apply_transform`)."""
    import cv2

    m = cv2.getRotationMatrix2D(((width - 1) / 2.0, (height - 1) / 2.0), t.angle_deg, 1.0)
    m[0, 2] += t.tx_px
    m[1, 2] += t.ty_px
    return m


def augment_crop(depth_m: np.ndarray, labels: np.ndarray, rng: np.random.Generator, params: AugmentParams | None,
                 crop: tuple[int, int], hand_prob: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """Beyond the thesis: the §3.3.1 transform (when ``params`` is given) and then a
    ``crop`` = (W, H) pixel window, warped straight into the window so only its pixels are
    computed. With probability ``hand_prob`` the window holds a random hand pixel of the
    transformed frame at a uniformly random place inside it; otherwise (or when no hand
    stays in view) the window is uniform over the frame. Depth (metres, NaN invalid) and
    labels move together; a flip swaps left and right as in :func:`apply_transform`."""
    import cv2

    h, w = labels.shape
    cw, ch = crop
    if cw > w or ch > h:
        raise ValueError(f"crop {cw}x{ch} is larger than the {w}x{h} frame")
    t = draw_transform(rng, params, w, h) if params is not None else Transform(0.0, 0.0, 0.0, False)
    if t.flip:
        depth_m = depth_m[:, ::-1]
        labels = swap_hands(labels[:, ::-1])
    m = transform_matrix(t, w, h)
    x0 = y0 = None
    if rng.random() < hand_prob:
        ys, xs = np.nonzero(labels)
        if len(xs):
            j = int(rng.integers(len(xs)))
            u, v = m @ np.array([xs[j], ys[j], 1.0])
            if 0 <= u < w and 0 <= v < h:  # the hand pixel is still in view after the shift
                x0 = int(np.clip(round(u - rng.uniform(0, cw)), 0, w - cw))
                y0 = int(np.clip(round(v - rng.uniform(0, ch)), 0, h - ch))
    if x0 is None:
        x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    m[0, 2] -= x0
    m[1, 2] -= y0
    d = cv2.warpAffine(np.ascontiguousarray(depth_m, dtype=np.float32), m, (cw, ch), flags=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    lab = cv2.warpAffine(np.ascontiguousarray(labels), m, (cw, ch), flags=cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return d, lab


def augment_pair(depth_m: np.ndarray, labels: np.ndarray, rng: np.random.Generator,
                 params: AugmentParams = AugmentParams()) -> tuple[np.ndarray, np.ndarray]:
    """Draw one transform and apply it to depth (metres) and labels; returns new arrays."""
    h, w = labels.shape
    return apply_transform(depth_m, labels, draw_transform(rng, params, w, h))
