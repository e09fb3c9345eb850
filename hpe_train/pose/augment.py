"""On-line augmentation of §6.5: each sample gets exactly ONE of none / CoM offset / scale / rotation.

The depth crop and the joint targets are derived from the same parameters (see
:mod:`hpe_train.pose.preprocess`), so they stay consistent by construction:

* offset: the cube centre moves by U(-30, 30) mm per axis; depth and joints are normalised
  around the moved centre;
* scale: the cube edge is multiplied by U(0.95, 1.05), which zooms the crop and rescales the
  normalised depth and joints together (the DeepPrior++ convention);
* rotation: the crop is turned in-plane by U(-180, 180) deg about its centre; joints follow
  in (u, v, z) space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("none", "offset", "scale", "rotation")


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of §6.5: offset in mm per axis, relative scale, rotation in degrees."""

    offset_mm: float = 30.0
    scale: float = 0.05
    rotation_deg: float = 180.0
    kinds: tuple[str, ...] = KINDS


@dataclass(frozen=True)
class Augmentation:
    """One drawn augmentation: CoM offset (mm, 3), cube scale factor and rotation (deg)."""

    kind: str = "none"
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0
    angle_deg: float = 0.0


def sample_augmentation(rng: np.random.Generator, cfg: AugmentConfig = AugmentConfig()) -> Augmentation:
    """Draw one kind uniformly from ``cfg.kinds`` and its parameter uniformly from its range."""
    kind = cfg.kinds[int(rng.integers(len(cfg.kinds)))]
    if kind == "offset":
        return Augmentation(kind, tuple(float(v) for v in rng.uniform(-cfg.offset_mm, cfg.offset_mm, 3)))
    if kind == "scale":
        return Augmentation(kind, scale=float(rng.uniform(1 - cfg.scale, 1 + cfg.scale)))
    if kind == "rotation":
        return Augmentation(kind, angle_deg=float(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg)))
    return Augmentation()
