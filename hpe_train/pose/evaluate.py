"""Pose metrics (DESIGN §7): mean joint error, per-joint error, frames within a threshold."""

from __future__ import annotations

import numpy as np

from hpe_train.pose.msra import JOINT_NAMES

#: Thresholds (mm) of the frames-within-threshold curve (Figure 21).
THRESHOLDS_MM = np.arange(0, 81, 1.0)


def joint_errors(pred_mm: np.ndarray, gt_mm: np.ndarray) -> np.ndarray:
    """Euclidean error (mm) per frame and joint: (N, 21)."""
    return np.linalg.norm(np.asarray(pred_mm, np.float64) - np.asarray(gt_mm, np.float64), axis=-1)


def frames_within(errors_mm: np.ndarray, thresholds_mm: np.ndarray = THRESHOLDS_MM) -> np.ndarray:
    """Fraction of frames whose WORST joint error is <= each threshold (mm)."""
    worst = np.asarray(errors_mm).max(axis=1)
    return (worst[None, :] <= np.asarray(thresholds_mm)[:, None]).mean(axis=1)


class PoseMetrics:
    """Accumulates per-frame joint errors; ``compute()`` gives the summary, ``str()`` one line.

    >>> m = PoseMetrics(); m.update(pred_mm, gt_mm); m.compute()["mean_error_mm"]
    """

    def __init__(self, joint_names: tuple[str, ...] = JOINT_NAMES):
        self.joint_names = joint_names
        self._errors: list[np.ndarray] = []

    def update(self, pred_mm: np.ndarray, gt_mm: np.ndarray) -> None:
        """Add a batch: predictions and ground truth (B, 21, 3) in camera mm."""
        pred_mm, gt_mm = np.asarray(pred_mm), np.asarray(gt_mm)
        if pred_mm.shape != gt_mm.shape or pred_mm.ndim != 3:
            raise ValueError(f"expected two (B, J, 3) arrays, got {pred_mm.shape} and {gt_mm.shape}")
        self._errors.append(joint_errors(pred_mm, gt_mm))

    @property
    def errors(self) -> np.ndarray:
        """All errors so far, (N, 21) mm."""
        if not self._errors:
            return np.zeros((0, len(self.joint_names)))
        return np.concatenate(self._errors)

    def __len__(self) -> int:
        return int(sum(len(e) for e in self._errors))

    def compute(self) -> dict:
        """``frames``, ``mean_error_mm``, ``per_joint_mm`` (21), ``median_worst_mm``,
        ``frames_within`` (fractions at ``thresholds_mm`` 0..80 mm)."""
        e = self.errors
        if len(e) == 0:
            raise ValueError("no frames evaluated")
        return {
            "frames": int(len(e)),
            "mean_error_mm": float(e.mean()),
            "per_joint_mm": e.mean(axis=0).tolist(),
            "median_worst_mm": float(np.median(e.max(axis=1))),
            "thresholds_mm": THRESHOLDS_MM.tolist(),
            "frames_within": frames_within(e).tolist(),
        }

    def __str__(self) -> str:
        if not len(self):
            return "PoseMetrics(no frames)"
        c = self.compute()
        w = dict(zip(c["thresholds_mm"], c["frames_within"], strict=True))
        return (f"mean joint error {c['mean_error_mm']:.2f} mm over {c['frames']} frames; "
                f"worst joint <= 20 mm in {100 * w[20.0]:.1f} %, <= 40 mm in {100 * w[40.0]:.1f} % of frames")
