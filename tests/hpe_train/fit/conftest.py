"""Fixtures of the fit tests: one clean synthetic frame of a known left hand at 320x240."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.camera import Intrinsics
from glovelabel.synth import HandInstance, Scene, render
from glovelabel.synth.hand import theta_from

INTR = Intrinsics(241.42, 241.42, 160.0, 120.0, 320, 240)
FINGERS_DEG = [(30, 5, 40, 20), (10, 0, 20, 10), (50, 0, 60, 30), (20, -5, 30, 10), (20, 10, 20, 20)]


@pytest.fixture(scope="session")
def true_theta() -> np.ndarray:
    return theta_from((0.0, 0.02, 0.45), (10, -15, 5), FINGERS_DEG)


@pytest.fixture(scope="session")
def clean_frame(true_theta):
    """(depth float32 m, mask bool, intrinsics) of the default-shape left hand at true_theta."""
    r = render(Scene(hands=(HandInstance(theta=tuple(true_theta)),)), INTR, want_color=False)
    return r.depth, r.labels == 1, INTR
