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
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), t.angle_deg, 1.0)
    m[0, 2] += t.tx_px
    m[1, 2] += t.ty_px
    d = cv2.warpAffine(np.ascontiguousarray(depth_m, dtype=np.float32), m, (w, h), flags=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    lab = cv2.warpAffine(np.ascontiguousarray(labels), m, (w, h), flags=cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return d, lab


def augment_pair(depth_m: np.ndarray, labels: np.ndarray, rng: np.random.Generator,
                 params: AugmentParams = AugmentParams()) -> tuple[np.ndarray, np.ndarray]:
    """Draw one transform and apply it to depth (metres) and labels; returns new arrays."""
    h, w = labels.shape
    return apply_transform(depth_m, labels, draw_transform(rng, params, w, h))
