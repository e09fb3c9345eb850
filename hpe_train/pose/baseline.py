"""Mean-pose baseline: the mean normalised training pose, placed in each test crop's cube.

It knows where the hand is (the CoM) but nothing about its pose, so it is the error a network
must beat to show it learned anything beyond hand localisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class MeanPose:
    """Mean of (joints - CoM) / (cube/2) over the training frames: (21, 3), unitless."""

    mean_norm: np.ndarray
    cube_mm: float

    @classmethod
    def fit(cls, joints_mm: np.ndarray, com_mm: np.ndarray, cube_mm: float) -> "MeanPose":
        """From training joints (N, 21, 3) mm and their crop centres (N, 3) mm (no augmentation)."""
        n = (np.asarray(joints_mm, np.float64) - np.asarray(com_mm, np.float64)[:, None]) / (cube_mm / 2)
        return cls(n.mean(0), float(cube_mm))

    def predict(self, com_mm: np.ndarray, cube_mm: np.ndarray | float | None = None) -> np.ndarray:
        """(B, 21, 3) camera mm for crops centred at ``com_mm`` (B, 3) with edge ``cube_mm``."""
        com = np.asarray(com_mm, np.float64)
        cube = np.broadcast_to(np.asarray(self.cube_mm if cube_mm is None else cube_mm, np.float64), com.shape[:1])
        return self.mean_norm[None] * (cube[:, None, None] / 2) + com[:, None, :]

    def to_dict(self) -> dict:
        """JSON-able form (stored in eval.json)."""
        return {"mean_norm": self.mean_norm.tolist(), "cube_mm": self.cube_mm}

    @classmethod
    def from_dict(cls, d: dict) -> "MeanPose":
        return cls(np.asarray(d["mean_norm"], np.float64), float(d["cube_mm"]))
