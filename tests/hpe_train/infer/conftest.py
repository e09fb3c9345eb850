"""Fixtures of the infer tests: untrained checkpoints of both tasks (seeded), one rendered hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from glovelabel.camera import Intrinsics
from glovelabel.synth import HandInstance, Scene, render
from glovelabel.synth.hand import theta_from

INTR = Intrinsics(241.42, 241.42, 160.0, 120.0, 320, 240)
FINGERS_DEG = [(30, 5, 40, 20), (10, 0, 20, 10), (50, 0, 60, 30), (20, -5, 30, 10), (20, 10, 20, 20)]


def save(path, name: str, config: dict, seed: int = 0):
    from hpe_train.engine import save_checkpoint
    from hpe_train.models.registry import create_model

    torch.manual_seed(seed)
    model = create_model(name)
    save_checkpoint(path, model=model, optimizer=None, epoch=1, config={"model": name, **config}, metrics={})
    return path


@pytest.fixture(scope="session")
def ckpts(tmp_path_factory):
    """{"seg": handseg-8 at 160x120, "pose": crossinfomobilenet-64}: untrained, seeded."""
    d = tmp_path_factory.mktemp("ckpt")
    return {"seg": save(d / "seg.pt", "handseg-8", {"size": [160, 112], "depth_range_m": [0.15, 1.5]}),
            "pose": save(d / "pose.pt", "crossinfomobilenet-64", {"cube_mm": 175.0})}


@pytest.fixture(scope="session")
def right_hand():
    """(depth float32 m NaN background, mask bool, intrinsics, joints (21, 3) mm) of a right hand."""
    theta = theta_from((0.02, 0.01, 0.42), (10, -15, 5), FINGERS_DEG)
    r = render(Scene(hands=(HandInstance(theta=tuple(theta), side="right"),)), INTR, want_color=False)
    return r.depth.astype(np.float32), r.labels == 2, INTR, r.joints["right"] * 1000.0
