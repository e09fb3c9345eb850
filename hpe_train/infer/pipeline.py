"""The demo's per-frame pipeline: depth -> HandSeg -> component vote -> each hand -> joints.

    pipe = Pipeline(HandSegPredictor(seg_ckpt), NetworkPoseEstimator(pose_ckpt))
    r = pipe.process(depth_m, intrinsics, t_s)     # -> FrameResult

For every hand the segmentation finds (both, not only the dominant one as in the thesis):
its mask at the input's resolution goes to the estimator (the network predictor, or anything
with the same ``estimate(depth_m, hand_mask, intrinsics, side)``, e.g. the PSO estimator),
which returns joints or a failure reason. A hand with fewer than ``min_pixels`` segmented
pixels is not a detection (speckle the vote kept). ``smoother``: optional
:class:`~hpe_train.infer.smooth.HandSmoother` (off by default). Per-stage wall times (ms) go
to ``FrameResult.times_ms`` and accumulate in :class:`StageTimer`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from glovelabel.camera import Intrinsics

SIDES = {1: "left", 2: "right"}
#: Fewest segmented pixels (input resolution) that count as a hand.
MIN_PIXELS = 100


@dataclass
class FrameResult:
    """``labels`` HxW uint8 (input resolution), ``hands`` estimates with joints (most pixels
    first), ``failures`` detected hands without joints, ``crop`` the dominant estimated hand's
    96x96 network input (or None), ``times_ms`` stage -> milliseconds."""

    labels: np.ndarray
    hands: list
    failures: list
    crop: np.ndarray | None
    times_ms: dict = field(default_factory=dict)


class StageTimer:
    """Sums of per-stage milliseconds over frames, for the summary."""

    def __init__(self):
        self.total: dict[str, float] = {}
        self.frames = 0

    def add(self, times_ms: dict) -> None:
        self.frames += 1
        for k, v in times_ms.items():
            self.total[k] = self.total.get(k, 0.0) + float(v)

    def mean_ms(self) -> dict[str, float]:
        """Stage -> mean ms per frame (and "total")."""
        n = max(self.frames, 1)
        out = {k: v / n for k, v in self.total.items()}
        out["total"] = sum(out.values())
        return out


class Pipeline:
    """HandSeg + a pose estimator over a sequence of frames (see the module doc)."""

    def __init__(self, seg, estimator, smoother=None, min_pixels: int = MIN_PIXELS):
        self.seg, self.estimator, self.smoother, self.min_pixels = seg, estimator, smoother, int(min_pixels)

    def segment(self, depth_m: np.ndarray) -> np.ndarray:
        """HxW uint8 labels (component vote) at the input's resolution."""
        return self.seg.predict(depth_m, postprocess="vote")

    def process(self, depth_m: np.ndarray, intrinsics: Intrinsics, t_s: float = float("nan")) -> FrameResult:
        """One frame: depth HxW float32 metres (NaN invalid), its intrinsics, time in seconds."""
        t0 = time.perf_counter()
        labels = self.segment(depth_m)
        t1 = time.perf_counter()
        hands, failures, crops = [], [], {}
        for k, side in SIDES.items():
            mask = labels == k
            if int(mask.sum()) < self.min_pixels:
                if self.smoother is not None:
                    self.smoother(side, None, t_s)
                continue
            e = self.estimator.estimate(depth_m, mask, intrinsics, side)
            if e.failure is None:
                if self.smoother is not None and np.isfinite(t_s):
                    j = self.smoother(side, e.joints_mm, t_s)
                    e = replace(e, joints_mm=j, joints_px=intrinsics.project(j))
                hands.append(e)
                crops[side] = getattr(self.estimator, "last_crop", None)
            else:
                if self.smoother is not None:
                    self.smoother(side, None, t_s)
                failures.append(e)
        hands.sort(key=lambda h: -h.pixels)
        failures.sort(key=lambda h: -h.pixels)
        t2 = time.perf_counter()
        crop = crops.get(hands[0].hand) if hands else None
        return FrameResult(labels, hands, failures, crop, {"seg_ms": 1e3 * (t1 - t0), "pose_ms": 1e3 * (t2 - t1)})
