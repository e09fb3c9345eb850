"""Run a trained pose checkpoint (CrossInfoMobileNet, CrossInfoNet) on one segmented hand.

The network was trained on RIGHT hands (MSRA15 and the synthetic MSRA-format data), so a left
hand is mirrored in and out: its depth is flipped left-right (the image of the point
(-x, y, z) under intrinsics with cx' = W - 1 - cx), the joints come back with x negated.

    est = NetworkPoseEstimator("models/crossinfomobilenet-128.pt")
    e = est.estimate(depth_m, hand_mask, intrinsics, "left")    # -> HandEstimate

``estimate`` has the interface of :class:`hpe_train.fit.estimator.PSOEstimator`
(docs/fit.md), so the demo can take either. Steps (thesis §6.4, docs/pose.md §2): hand-only
depth in mm (the mask's valid pixels; MSRA depth is hand-only), a robust centre of mass
(:func:`robust_com`), the 175 mm cube crop at 96x96, the network, joints back to camera mm
and their projections. It never raises on bad input: ``failure`` names the reason
(:data:`FAILURES`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from glovelabel.camera import Intrinsics
from hpe_train.checkpoint import load_model
from hpe_train.fit.estimator import HandEstimate
from hpe_train.infer.backend import Runner
from hpe_train.pose.preprocess import CROP_PX, CUBE_MM, DEPTH_BAND_MM, crop_depth, cube_bbox

#: Per-hand failure reasons (``HandEstimate.failure``, ``joints.jsonl``'s ``failure``): the
#: cases of thesis Table 4 that would otherwise give garbage.
FAILURES = {
    "no_hand": "no hand pixels were segmented",
    "com_invalid": "too few of the hand's pixels have valid depth for a centre of mass",
    "hand_at_border": "the hand is cut by the image border (its cube reaches out of the image)",
    "crop_empty": "the 96x96 crop around the centre of mass holds almost no hand depth",
    "bad_input": "depth and mask are not HxW arrays of the same shape, side is not left/right, "
                 "or no intrinsics were given",
}


#: Points the robust CoM uses at most (a hand at 640x480 and 30 cm has ~40k pixels).
MAX_COM_POINTS = 20000


@dataclass(frozen=True)
class PoseConfig:
    """Thresholds of the failure checks. ``min_depth_pixels``: valid depth pixels needed for
    the CoM; ``border_px``: a hand with more than ``border_touch_px`` mask pixels within this
    many pixels of the image edge AND a cube box more than ``border_out_frac`` outside the image
    is "at border"; ``min_crop_fraction``: share of the 96x96 crop that must be hand depth."""

    min_depth_pixels: int = 40
    border_px: int = 2
    border_touch_px: int = 8
    border_out_frac: float = 0.15
    min_crop_fraction: float = 0.02
    com_iterations: int = 3


def mirror_intrinsics(intr: Intrinsics) -> Intrinsics:
    """Intrinsics of the left-right flipped image (pixel u -> W - 1 - u)."""
    return Intrinsics(intr.fx, intr.fy, intr.width - 1 - intr.cx, intr.cy, intr.width, intr.height)


def hand_points(depth_mm: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) camera mm of the pixels with depth in the valid band, and their (N, 2) pixels (u, v)."""
    vs, us = np.nonzero((depth_mm > DEPTH_BAND_MM[0]) & (depth_mm < DEPTH_BAND_MM[1]))
    z = depth_mm[vs, us].astype(np.float64)
    pts = np.stack([(us - intr.cx) * z / intr.fx, (vs - intr.cy) * z / intr.fy, z], axis=1)
    return pts, np.stack([us, vs], axis=1)


def robust_com(depth_mm: np.ndarray, intr: Intrinsics, cube_mm: float = CUBE_MM, iterations: int = 3,
               min_points: int = 40) -> np.ndarray | None:
    """Centre of mass (3,) mm of a hand-only depth image, robust to invalid depth and to
    stray pixels (thesis Table 4, row 6: a CoM off the hand surface moves the crop).

    Start from the median of the valid points (not the mean: a forearm or flying pixels in the
    mask cannot drag it off the hand), then ``iterations`` times take the mean of the points
    within cube/2 of the current centre (a mean-shift step in 3D). None when fewer than
    ``min_points`` points are valid or within the cube."""
    pts, _ = hand_points(depth_mm, intr)
    if len(pts) < min_points:
        return None
    if len(pts) > MAX_COM_POINTS:  # a huge mask (a body segmented as hand): an even subsample is enough
        pts = pts[:: -(-len(pts) // MAX_COM_POINTS)]
    c = np.median(pts, axis=0)
    for _ in range(iterations):
        near = pts[np.linalg.norm(pts - c, axis=1) <= cube_mm / 2]
        if len(near) < min_points:
            return None
        c = near.mean(axis=0)
    return c


def _at_border(mask: np.ndarray, com: np.ndarray, intr: Intrinsics, cube_mm: float, cfg: PoseConfig) -> bool:
    b = cfg.border_px
    h, w = mask.shape
    edge = mask.copy()
    edge[b:h - b, b:w - b] = False
    if int(edge.sum()) <= cfg.border_touch_px:
        return False
    u0, v0, u1, v1 = cube_bbox(com, cube_mm, intr)
    area = max((u1 - u0) * (v1 - v0), 1e-9)
    inside = max(0.0, min(u1, w - 1) - max(u0, 0)) * max(0.0, min(v1, h - 1) - max(v0, 0))
    return 1.0 - inside / area > cfg.border_out_frac


class NetworkPoseEstimator:
    """A pose checkpoint's model behind the estimator interface (see the module doc).

    ``checkpoint``: any pose checkpoint (a seg one is refused with one line). ``backend``:
    "torch" or "onnx". Stateless over a sequence (``reset`` exists for the interface)."""

    OUTPUTS = ("joints", "heatmaps")

    def __init__(self, checkpoint: str | Path, backend: str = "torch", threads: int = 0,
                 config: PoseConfig = PoseConfig()):
        self.model, payload = load_model(checkpoint, "pose")
        self.cube_mm = float(payload["config"].get("cube_mm", CUBE_MM))
        self.name = payload["config"]["model"]
        self.path = Path(checkpoint)
        self.config = config
        self.runner = Runner(self.model, np.zeros((1, 1, CROP_PX, CROP_PX), np.float32), backend, threads,
                             outputs=self.OUTPUTS)
        self.last_crop: np.ndarray | None = None  # the 96x96 network input of the last call (overlay)

    def reset(self) -> None:
        """Nothing to forget (one frame at a time); the interface of PSOEstimator."""
        self.last_crop = None

    def _fail(self, side: str, reason: str, pixels: int = 0) -> HandEstimate:
        return HandEstimate(side, None, None, pixels, 0.0, reason)

    def estimate(self, depth_m, hand_mask, intrinsics: Intrinsics | None, side: str) -> HandEstimate:
        """Joints of one hand (see the module doc). ``depth_m`` HxW float32 metres (NaN invalid),
        ``hand_mask`` HxW bool, ``intrinsics`` at that resolution, ``side`` 'left' | 'right'."""
        self.last_crop = None
        depth = np.asarray(depth_m, dtype=np.float32) if depth_m is not None else None
        mask = np.asarray(hand_mask, dtype=bool) if hand_mask is not None else None
        if (intrinsics is None or side not in ("left", "right") or depth is None or mask is None
                or depth.ndim != 2 or depth.shape != mask.shape):
            return self._fail(side, "bad_input")
        pixels = int(mask.sum())
        if pixels == 0:
            return self._fail(side, "no_hand")
        cfg = self.config
        hand_mm = np.where(mask & np.isfinite(depth), np.nan_to_num(depth) * np.float32(1000.0), np.float32(0.0))
        intr = intrinsics
        if side == "left":
            hand_mm, mask, intr = hand_mm[:, ::-1].copy(), mask[:, ::-1], mirror_intrinsics(intrinsics)
        com = robust_com(hand_mm, intr, self.cube_mm, cfg.com_iterations, cfg.min_depth_pixels)
        if com is None:
            return self._fail(side, "com_invalid", pixels)
        if _at_border(mask, com, intr, self.cube_mm, cfg):
            return self._fail(side, "hand_at_border", pixels)
        crop, info = crop_depth(hand_mm, com, intr, self.cube_mm)
        if float((crop < 1.0).mean()) < cfg.min_crop_fraction:
            return self._fail(side, "crop_empty", pixels)
        self.last_crop = crop
        out = self.runner(crop[None, None])
        joints = info.to_mm(out["joints"][0])
        # Confidence: mean over joints of the extractor heatmap's peak (targets peak near 1).
        score = float(np.clip(out["heatmaps"][0].reshape(21, -1).max(1), 0.0, 1.0).mean())
        if side == "left":
            joints = joints * np.array([-1.0, 1.0, 1.0])
        uv = intrinsics.project(joints)
        return HandEstimate(side, joints.astype(np.float64), uv.astype(np.float64), pixels, score, None,
                            extra={"com_mm": (com * np.array([-1.0, 1.0, 1.0]) if side == "left" else com).tolist()})
