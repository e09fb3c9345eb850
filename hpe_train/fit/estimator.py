"""The PSO hand-pose estimator: one segmented hand per call, stateful over a sequence.

Interface (the one a network predictor should offer too, so the demo can swap them)::

    est = PSOEstimator(FitConfig.thesis())         # or FitConfig.refined()
    for depth_m, mask, intr in frames:              # one sequence
        e = est.estimate(depth_m, mask, intr, side)  # -> HandEstimate
    est.reset()                                     # before the next sequence

``estimate`` takes ``depth_m`` HxW float32 metres (NaN invalid), ``hand_mask`` HxW bool (the
hand's pixels, e.g. labels == 1 for a left hand), ``intrinsics`` (``glovelabel.camera.
Intrinsics`` at that resolution, or None) and ``side`` 'left' | 'right'. It never raises on
bad input: it returns a :class:`HandEstimate` whose ``failure`` names the reason (see
:data:`FAILURES`) and whose joints are None. State: the previous frame's parameters (the
next frame's start) and the hand's scale (estimated over the first frames of a sequence).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.synth.hand import HandShape, rest_pose
from hpe_train.fit.cloud import MIRROR, from_model_space, hand_cloud, largest_component, to_model_space
from hpe_train.fit.model import FitModel
from hpe_train.fit.penalty import Objective, Silhouette, Weights
from hpe_train.fit.pso import THESIS_SCHEDULE, PSOParams, Stage, run_schedule
from hpe_train.fit.refine import refine

#: Per-frame failure reasons (``HandEstimate.failure``).
FAILURES = {
    "no_intrinsics": "no camera intrinsics were given",
    "bad_input": "depth and mask are not HxW arrays of the same shape, or side is not left/right",
    "no_hand_pixels": "the hand mask is empty",
    "too_few_points": "fewer than min_points hand pixels have valid depth",
}

#: Inlier distance of ``HandEstimate.score``, metres.
SCORE_INLIER_M = 0.005


@dataclass(frozen=True, eq=False)
class HandEstimate:
    """One hand's estimate. ``joints_mm`` (21, 3) camera space mm, MSRA order, x right, y
    down, z forward; ``joints_px`` (21, 2) pixels (u, v) at the input's resolution;
    ``pixels`` hand pixels with valid depth; ``score`` in [0, 1] (PSO: the fraction of cloud
    points within 5 mm of the fitted surface); ``failure`` None or a key of FAILURES;
    ``params`` the estimator's own parameters (PSO: theta (26,) of ``glovelabel.synth.hand``
    for ``side``, the wrist in camera metres, with ``HandShape.default().scaled(scale)``);
    ``extra`` diagnostics (penalty terms, timings)."""

    hand: str
    joints_mm: np.ndarray | None
    joints_px: np.ndarray | None
    pixels: int
    score: float
    failure: str | None
    params: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def _scale_grid() -> tuple[float, ...]:
    return tuple(float(s) for s in np.round(np.arange(0.76, 1.325, 0.04), 3))


@dataclass(frozen=True)
class FitConfig:
    """Everything the PSO estimator does. ``thesis()`` is §4 as written; ``refined()`` adds
    the extra terms, LM refinement and re-initialisation."""

    schedule: tuple[Stage, ...] = THESIS_SCHEDULE
    pso: PSOParams = PSOParams()
    weights: Weights = Weights()
    target_points: int = 450
    min_points: int = 30
    refine_iterations: int = 0
    #: Re-initialise (fit again from the rest pose at the cloud's centre, keep the better fit)
    #: when the data term after fitting exceeds this many mm; None = never.
    reinit_above_mm: float | None = None
    #: Start every frame from the rest pose (ignore the previous frame).
    from_scratch: bool = False
    #: The hand's scale (1 = the default model); None = estimated over ``scale_frames``.
    scale: float | None = None
    scale_frames: int = 3
    #: Weight of the silhouette term in the scale search's criterion (data term + this x mm
    #: outside the silhouette): the data term alone favours a too large hand (docs/fit.md).
    scale_silhouette: float = 3.0
    scale_grid: tuple[float, ...] = field(default_factory=_scale_grid)
    largest_component: bool = True
    k_cand: int = 3
    #: Threads per penalty evaluation (1 or 2: the particles split in halves); see docs/fit.md.
    threads: int = 1
    seed: int = 0

    @classmethod
    def thesis(cls, **kw) -> "FitConfig":
        return cls(**kw)

    @classmethod
    def refined(cls, **kw) -> "FitConfig":
        base = dict(weights=Weights.extras(), refine_iterations=5, reinit_above_mm=4.0)
        base.update(kw)
        return cls(**base)


class PSOEstimator:
    """SDF model fitting by PSO (thesis §4), see the module doc for the interface."""

    name = "pso"

    def __init__(self, config: FitConfig | None = None):
        self.config = FitConfig() if config is None else config
        self.model = FitModel(HandShape.default())
        self.reset()

    def reset(self) -> None:
        """Forget the sequence: previous fit, scale estimates, frame counter."""
        self._prev: dict[str, np.ndarray] = {}
        self._scales: dict[str, list[float]] = {}
        self._frame = 0

    def scale(self, side: str) -> float:
        """The hand's current scale estimate (1.0 before any)."""
        if self.config.scale is not None:
            return float(self.config.scale)
        est = self._scales.get(side, [])
        return float(np.median(est)) if est else 1.0

    def _fail(self, side, reason: str, pixels: int = 0) -> HandEstimate:
        return HandEstimate(side, None, None, pixels, 0.0, reason)

    def estimate(self, depth_m, hand_mask, intrinsics: Intrinsics | None, side: str) -> HandEstimate:
        """Fit one frame (see the module doc)."""
        cfg = self.config
        self._frame += 1
        if intrinsics is None:
            return self._fail(side, "no_intrinsics")
        depth = np.asarray(depth_m, dtype=np.float32) if depth_m is not None else None
        mask = np.asarray(hand_mask, dtype=bool) if hand_mask is not None else None
        if (side not in ("left", "right") or depth is None or mask is None or depth.ndim != 2
                or depth.shape != mask.shape):
            return self._fail(side, "bad_input")
        if not mask.any():
            return self._fail(side, "no_hand_pixels")
        if cfg.largest_component:
            mask = largest_component(mask)
        cloud = hand_cloud(depth, mask, intrinsics, cfg.target_points)
        if cloud.pixels < cfg.min_points or len(cloud.points) < min(cfg.min_points, cfg.target_points // 4):
            return self._fail(side, "too_few_points", cloud.pixels)
        rng = np.random.default_rng([cfg.seed, self._frame])
        theta, obj, info = self._fit(cloud.points, mask, intrinsics, side, rng)
        return self._result(theta, obj, cloud, intrinsics, side, info)

    def _objective(self, points, mask, intr, side, scale, prev, silhouette: bool = False) -> Objective:
        cfg = self.config
        sil = None
        if cfg.weights.silhouette or silhouette:
            dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)
            sil = Silhouette(dist, intr.fx, intr.fy, intr.cx, intr.cy, side == "right")
        return Objective(self.model, to_model_space(points, side, scale), cfg.weights,
                         prev=prev, silhouette=sil, k_cand=cfg.k_cand, threads=cfg.threads)

    def _start_from_cloud(self, pts_model: np.ndarray) -> np.ndarray:
        """Rest pose with the palm's centre behind the cloud's mean (§4.5's first-frame start)."""
        s = self.model.shape
        c = pts_model.mean(axis=0)
        # At rest the canonical palm centre (0, y0 + L/2, 0) maps to (0, -(y0 + L/2), 0) in the
        # camera, and the visible cloud is the palm's front face, half a thickness nearer.
        return rest_pose(c + np.array([0.0, s.palm_y0 + 0.5 * s.palm_length, 0.5 * s.palm_thickness]))

    def _run(self, obj: Objective, start: np.ndarray, rng) -> tuple[np.ndarray, float]:
        cfg = self.config
        theta, _ = run_schedule(obj, start, cfg.schedule, cfg.pso, rng)
        if cfg.refine_iterations:
            return refine(obj, theta, cfg.refine_iterations)
        return theta, float(obj(theta[None])[0])

    def _fit(self, points, mask, intr, side, rng):
        cfg = self.config
        scale = self.scale(side)
        prev = None if cfg.from_scratch else self._prev.get(side)
        obj = self._objective(points, mask, intr, side, scale, prev)
        fresh = self._start_from_cloud(obj.points)
        theta, value = self._run(obj, fresh if prev is None else prev, rng)
        reinit = False
        if (prev is not None and cfg.reinit_above_mm is not None
                and obj.breakdown(theta)["data"] > cfg.reinit_above_mm):
            t2, v2 = self._run(obj, fresh, rng)
            if v2 < value:
                theta, value, reinit = t2, v2, True
        if cfg.scale is None and len(self._scales.get(side, [])) < cfg.scale_frames:
            theta, obj = self._estimate_scale(points, mask, intr, side, theta, scale, prev)
        self._prev[side] = theta
        return theta, obj, {"reinit": reinit}

    def _estimate_scale(self, points, mask, intr, side, theta, scale, prev):
        """Grid search of the hand's scale: at each candidate the fit is refined by LM and the
        one with the smallest data term plus ``scale_silhouette`` x its silhouette term is kept
        (the data term only sees the cloud: a larger hand covers more of it and is never
        penalised for reaching beyond it); the sequence's scale is the median so far."""
        best = (np.inf, scale, theta)
        w_sil = self.config.scale_silhouette
        for s in self.config.scale_grid:
            t = theta.copy()
            t[:3] *= scale / s
            obj = self._objective(points, mask, intr, side, s, None, silhouette=w_sil > 0)
            t, _ = refine(obj, t, 3)
            b = obj.breakdown(t)
            d = b["data"] + w_sil * b["silhouette"]
            if d < best[0]:
                best = (d, s, t)
        self._scales.setdefault(side, []).append(best[1])
        new = self.scale(side)
        t = best[2].copy()
        t[:3] *= best[1] / new
        obj = self._objective(points, mask, intr, side, new, prev)
        return t, obj

    def _result(self, theta, obj: Objective, cloud, intr: Intrinsics, side: str, info: dict) -> HandEstimate:
        scale = self.scale(side)
        posed = self.model.pose(theta[None])
        joints_m = from_model_space(posed.joints_camera()[0], side, scale)
        sdf = self.model.sdf(obj.points, posed)[0] * scale
        terms = obj.breakdown(theta)
        extra = dict(info, scale=scale, points=len(cloud.points), step=cloud.step, **{f"{k}_term": v for k, v in terms.items()})
        return HandEstimate(side, joints_m * 1000.0, intr.project(joints_m), cloud.pixels,
                            float(np.mean(np.abs(sdf) <= SCORE_INLIER_M)), None,
                            params=model_to_side_theta(theta, side, scale), extra=extra)


def model_to_side_theta(theta: np.ndarray, side: str, scale: float) -> np.ndarray:
    """Model-space left-hand theta -> ``glovelabel.synth.hand`` theta for ``side`` at ``scale``.

    Mirroring x conjugates the rotations about y and z (angle -> -angle, i.e. u -> 1 - u on
    the [0, 1] scale) and keeps the one about x; the finger angles are unchanged."""
    t = np.asarray(theta, dtype=np.float64).copy()
    t[:3] = t[:3] * scale
    if side == "right":
        t[:3] = t[:3] * MIRROR
        t[4:6] = 1.0 - t[4:6]
    return t


__all__ = ["FAILURES", "FitConfig", "HandEstimate", "PSOEstimator", "model_to_side_theta"]
