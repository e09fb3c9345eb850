"""Network input of §6.4: centre of mass, 175 mm cube, 96x96 crop, depth and joint normalisation.

One 2x3 affine maps full-image pixels to crop pixels (crop + scale + optional in-plane rotation),
applied with a single ``cv2.warpAffine`` on the full frame: no per-pixel Python.

Units: depth in millimetres (0 = invalid), joints and CoM in camera-space millimetres
(x right, y down, z forward), pixels at the frame's resolution unless a name says "crop"
(96x96) or "hm" (24x24 heatmap). Pixel centres sit at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glovelabel.camera import Intrinsics

CUBE_MM = 175.0
CROP_PX = 96
#: Valid hand depth band (mm) used for the centre of mass; MSRA depth is hand-only.
DEPTH_BAND_MM = (150.0, 1500.0)


def center_of_mass(depth_mm: np.ndarray, intr: Intrinsics, cube_mm: float = CUBE_MM,
                   band_mm: tuple[float, float] = DEPTH_BAND_MM) -> np.ndarray | None:
    """3D centre of mass (mm) of the hand's valid depth pixels, or None if there are none.

    Pixels outside ``band_mm`` are invalid; of the rest only those within cube/2 of the median
    depth count, so a stray background blob does not drag the CoM off the hand.
    """
    d = depth_mm
    vs, us = np.nonzero((d > band_mm[0]) & (d < band_mm[1]))
    if len(us) == 0:
        return None
    z = d[vs, us].astype(np.float64)
    keep = np.abs(z - np.median(z)) <= cube_mm / 2
    us, vs, z = us[keep], vs[keep], z[keep]
    x = (us - intr.cx) * z / intr.fx
    y = (vs - intr.cy) * z / intr.fy
    return np.array([x.mean(), y.mean(), z.mean()], np.float64)


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)


def cube_bbox(com_mm: np.ndarray, cube_mm: float, intr: Intrinsics) -> tuple[float, float, float, float]:
    """Bounding box (u0, v0, u1, v1) in pixels of the projected 8 corners of the cube around the CoM."""
    p = np.asarray(com_mm, np.float64)[None, :] + _CORNERS * (cube_mm / 2)
    uv = intr.project(p)
    return float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max())


def crop_affine(com_mm: np.ndarray, cube_mm: float, intr: Intrinsics, angle_deg: float = 0.0,
                out_px: int = CROP_PX) -> np.ndarray:
    """2x3 affine: full-image pixel -> crop pixel (``out_px`` square), rotation about the crop centre.

    The scale makes the longer edge of the cube's bounding box span the crop (aspect kept). The
    crop is centred on the CoM's projection, which §5.3.1 puts in the middle of the input; it is
    within a few pixels of the box centre, and it keeps the CoM fixed under rotation.
    """
    u0, v0, u1, v1 = cube_bbox(com_mm, cube_mm, intr)
    s = out_px / max(u1 - u0, v1 - v0)
    c = (out_px - 1) / 2.0
    uc, vc = intr.project(np.asarray(com_mm, np.float64)[None])[0]
    m = np.array([[s, 0.0, c - s * uc], [0.0, s, c - s * vc], [0.0, 0.0, 1.0]])
    if angle_deg:
        a = np.deg2rad(angle_deg)
        ca, sa = np.cos(a), np.sin(a)
        # Positive angle turns the image counter-clockwise as displayed (rows grow downwards).
        r = np.array([[ca, sa, c - ca * c - sa * c], [-sa, ca, c + sa * c - ca * c], [0.0, 0.0, 1.0]])
        m = r @ m
    return m[:2]


def normalise_depth(crop_mm: np.ndarray, z_com_mm: float, cube_mm: float) -> np.ndarray:
    """(d - z_com) / (cube/2) clipped to [-1, 1]; invalid (0) and far pixels go to +1 (far face)."""
    n = (crop_mm - np.float32(z_com_mm)) * np.float32(2.0 / cube_mm)
    n[crop_mm <= 0] = 1.0
    np.clip(n, -1.0, 1.0, out=n)
    return n


@dataclass(frozen=True, eq=False)
class CropInfo:
    """Everything needed to map between camera mm and the normalised 96x96 crop of one frame.

    ``com_mm`` (3,) is the (possibly offset) cube centre, ``cube_mm`` its (possibly scaled) edge,
    ``affine`` the 2x3 full-image -> crop pixel map, ``angle_deg`` its in-plane rotation.
    """

    com_mm: np.ndarray
    cube_mm: float
    affine: np.ndarray
    angle_deg: float
    intr: Intrinsics

    def _unrotated(self) -> np.ndarray:
        return crop_affine(self.com_mm, self.cube_mm, self.intr, 0.0)

    def crop_px(self, joints_mm: np.ndarray) -> np.ndarray:
        """(J, 3) camera mm -> (J, 2) crop pixel coordinates (u, v) of their projections."""
        uv = self.intr.project(joints_mm)
        return uv @ self.affine[:, :2].T + self.affine[:, 2]

    def to_normalised(self, joints_mm: np.ndarray) -> np.ndarray:
        """Camera mm -> the network target (J, 3): the rotated joint minus CoM, over cube/2.

        A rotated crop shows each pixel with its depth unchanged at a rotated position, so the
        matching joint is its projection rotated the same way and back-projected at its own z.
        """
        j = np.asarray(joints_mm, np.float64)
        if self.angle_deg:
            q = self.crop_px(j)
            full = _apply_inverse(self._unrotated(), q)
            z = j[:, 2]
            j = np.stack([(full[:, 0] - self.intr.cx) * z / self.intr.fx,
                          (full[:, 1] - self.intr.cy) * z / self.intr.fy, z], axis=1)
        return ((j - self.com_mm) / (self.cube_mm / 2)).astype(np.float32)

    def to_mm(self, joints_norm: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_normalised`: network output (J, 3) -> camera mm (J, 3)."""
        j = np.asarray(joints_norm, np.float64) * (self.cube_mm / 2) + self.com_mm
        if self.angle_deg:
            q = self._unrotated()
            uv = self.intr.project(j) @ q[:, :2].T + q[:, 2]
            full = _apply_inverse(self.affine, uv)
            z = j[:, 2]
            j = np.stack([(full[:, 0] - self.intr.cx) * z / self.intr.fx,
                          (full[:, 1] - self.intr.cy) * z / self.intr.fy, z], axis=1)
        return j


def _apply_inverse(affine: np.ndarray, pts: np.ndarray) -> np.ndarray:
    m = np.vstack([affine, [0.0, 0.0, 1.0]])
    inv = np.linalg.inv(m)
    return pts @ inv[:2, :2].T + inv[:2, 2]


def crop_depth(depth: np.ndarray, com_mm: np.ndarray, intr: Intrinsics, cube_mm: float = CUBE_MM,
               angle_deg: float = 0.0, out_px: int = CROP_PX, unit_mm: float = 1.0) -> tuple[np.ndarray, CropInfo]:
    """Crop + normalise one frame: (out_px, out_px) float32 in [-1, 1] and its :class:`CropInfo`.

    ``depth``: (H, W) float32 mm, or the raw uint16 of a shard with ``unit_mm`` mm per step (the
    warp then runs on uint16 and only the 96x96 crop is converted). Nearest-neighbour sampling:
    interpolating depth would invent surfaces between the hand and the invalid background.
    """
    import cv2

    com_mm = np.asarray(com_mm, np.float64)
    a = crop_affine(com_mm, cube_mm, intr, angle_deg, out_px)
    crop = cv2.warpAffine(depth, a, (out_px, out_px), flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    crop = crop.astype(np.float32)
    if unit_mm != 1.0:
        crop *= np.float32(unit_mm)
    return normalise_depth(crop, float(com_mm[2]), cube_mm), CropInfo(com_mm, float(cube_mm), a, float(angle_deg), intr)


def denormalise_batch(joints_norm: np.ndarray, com_mm: np.ndarray, cube_mm: np.ndarray) -> np.ndarray:
    """Unrotated crops: (B, J, 3) network output -> camera mm, given per-sample CoM (B, 3) and cube (B,)."""
    return (np.asarray(joints_norm, np.float64) * (np.asarray(cube_mm, np.float64)[:, None, None] / 2)
            + np.asarray(com_mm, np.float64)[:, None, :])
