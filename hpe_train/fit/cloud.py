"""Hand point cloud from a depth frame and a hand mask (thesis §4.1.1-4.1.2).

The depth map is downscaled by keeping every ``step``-th pixel in both directions and the
intrinsics by ``K_alpha`` with alpha = 1 / step (eq. 2): the kept pixel (i', j') is the
original pixel (step i', step j'), so ``K_alpha`` back-projects it exactly (eq. 3). The
thesis used a fixed step 4 at 640x480 (~450 points); here the step is the smallest one that
leaves at most about ``target_points`` hand points, so any resolution or hand distance gives
the same budget.

Model space: the SDF model is a LEFT hand of the default size, so a right hand's cloud is
mirrored (x -> -x, camera metres) and every cloud is divided by the hand's scale (a scaling
about the camera centre, which keeps every projection, §4.1's "the point cloud needs to be
scaled to match the size of the model").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from glovelabel.camera import Intrinsics

MIRROR = np.array([-1.0, 1.0, 1.0])


@dataclass(frozen=True, eq=False)
class HandCloud:
    """``points`` (N, 3) camera metres (not mirrored), the mask's ``pixels`` (valid depth) and
    the downscale ``step`` used."""

    points: np.ndarray
    pixels: int
    step: int


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a bool mask (the thesis's dominant hand)."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask.astype(bool)
    return lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def hand_cloud(depth_m: np.ndarray, mask: np.ndarray, intr: Intrinsics, target_points: int = 450,
               max_depth_spread_m: float = 0.15) -> HandCloud:
    """Points of the hand pixels with valid depth, downscaled to ~``target_points``.

    ``depth_m`` HxW float32 metres (NaN invalid), ``mask`` HxW bool at the same resolution,
    ``intr`` at that resolution. Points farther than ``max_depth_spread_m`` from the median
    depth (mask pixels bleeding onto the background) are dropped.
    """
    valid = mask & np.isfinite(depth_m) & (depth_m > 0)
    n = int(valid.sum())
    step = max(1, int(np.ceil(np.sqrt(n / max(target_points, 1))))) if n else 1
    sub_valid = valid[::step, ::step]
    K = intr.scaled(1.0 / step)
    ii, jj = np.nonzero(sub_valid)
    z = depth_m[::step, ::step][ii, jj].astype(np.float64)
    pts = np.stack([(jj - K.cx) * z / K.fx, (ii - K.cy) * z / K.fy, z], axis=1)
    if len(pts):
        pts = pts[np.abs(z - np.median(z)) <= max_depth_spread_m]
    return HandCloud(pts, n, step)


def to_model_space(points: np.ndarray, side: str, scale: float) -> np.ndarray:
    """Camera metres -> model space (mirrored for a right hand, divided by ``scale``)."""
    p = np.asarray(points, dtype=np.float64)
    return (p * MIRROR if side == "right" else p) / scale


def from_model_space(points: np.ndarray, side: str, scale: float) -> np.ndarray:
    """Inverse of :func:`to_model_space`."""
    p = np.asarray(points, dtype=np.float64) * scale
    return p * MIRROR if side == "right" else p
