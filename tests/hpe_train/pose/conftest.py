"""Fixtures for the pose tests: tiny MSRA15-format folders written with numpy, and shards from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

F, CX, CY, W, H = 241.42, 160.0, 120.0, 320, 240


def fake_hand(rng: np.random.Generator) -> np.ndarray:
    """(21, 3) canonical joints (mm, y down, z > 0): a wrist plus 5 fanned fingers of 4 joints."""
    centre = np.array([rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(300, 420)])
    wrist = centre + [0, 60, 0]
    joints = [wrist]
    order = [1, 2, 3, 4, 0]  # MSRA order: index, middle, ring, little, then thumb
    curl = rng.uniform(0, 1)
    for f in order:
        ang = np.deg2rad(-60 + 30 * f + rng.normal(0, 3)) if f else np.deg2rad(-80)
        base = wrist + [25 * np.sin(ang), -40 * np.cos(ang) - 10, 0]
        for k in range(4):
            step = 14 * (k + 1)
            joints.append(base + [step * np.sin(ang), -step * np.cos(ang) * (1 - 0.5 * curl), 8 * curl * k])
    return np.array(joints)


def render_depth(joints: np.ndarray) -> np.ndarray:
    """(H, W) float32 mm: the union of discs of radius 9 mm around each projected joint."""
    d = np.zeros((H, W), np.float32)
    vv, uu = np.mgrid[0:H, 0:W]
    for x, y, z in joints:
        u, v, r = F * x / z + CX, F * y / z + CY, F * 9.0 / z
        m = (uu - u) ** 2 + (vv - v) ** 2 <= r * r
        surf = np.float32(z - 6.0)
        d[m] = np.where(d[m] > 0, np.minimum(d[m], surf), surf)
    return d


def write_bin(path: Path, depth: np.ndarray) -> None:
    vs, us = np.nonzero(depth > 0)
    left, top, right, bottom = int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1
    head = np.array([W, H, left, top, right, bottom], "<u4").tobytes()
    path.write_bytes(head + depth[top:bottom, left:right].astype("<f4").tobytes())


def write_msra(root: Path, subjects=("P0", "P1"), gestures=("1", "2"), frames: int = 3,
               y_convention: str = "up", seed: int = 0) -> dict:
    """Write a tiny MSRA15-layout dataset; returns {(subject, gesture): (depths, canonical joints)}."""
    rng = np.random.default_rng(seed)
    truth = {}
    for s in subjects:
        for g in gestures:
            gdir = root / s / g
            gdir.mkdir(parents=True)
            js, ds, lines = [], [], [str(frames)]
            for i in range(frames):
                j = fake_hand(rng)
                d = render_depth(j)
                write_bin(gdir / f"{i:06d}_depth.bin", d)
                stored = j.copy()
                stored[:, 2] *= -1
                if y_convention == "up":
                    stored[:, 1] *= -1
                lines.append(" ".join(f"{v:.6f}" for v in stored.ravel()))
                # What a reader should give back: joint.txt holds 6 decimals.
                back = np.array([float(f"{v:.6f}") for v in stored.ravel()], np.float32).reshape(21, 3)
                js.append(back)
                ds.append(d)
            (gdir / "joint.txt").write_text("\n".join(lines) + "\n")
            truth[(s, g)] = (np.stack(ds), np.stack(js))
    return truth


@pytest.fixture
def msra_writer():
    return write_msra


@pytest.fixture(scope="session")
def pose_data(tmp_path_factory) -> Path:
    """A 3-subject pose dataset (shards) imported from a tiny MSRA-format folder."""
    from hpe_train.pose.msra import import_msra

    root = tmp_path_factory.mktemp("msra")
    write_msra(root, subjects=("P0", "P1", "P2"), gestures=("1", "2", "3"), frames=8, seed=1)
    out = tmp_path_factory.mktemp("shards")
    import_msra(root, out, progress=False, log=lambda *_: None)
    return out


TINY = "test-tiny-pose"


def build_tiny_pose(width: int = 8):
    """A ~10k-parameter stand-in with the pose models' output dict (E1's contract)."""
    from torch import nn

    palm = [0, 1, 5, 9, 13, 17]
    finger = [i for i in range(21) if i not in palm]

    class TinyPose(nn.Module):
        def __init__(self):
            super().__init__()
            self.feat = nn.Sequential(nn.Conv2d(1, width, 5, 2, 2), nn.BatchNorm2d(width), nn.ReLU(),
                                      nn.Conv2d(width, 2 * width, 3, 2, 1), nn.ReLU())  # 24x24
            self.hm = nn.Conv2d(2 * width, 21, 1)
            self.fc = nn.Linear(2 * width * 6 * 6, 63)

        def forward(self, x):
            f = self.feat(x)
            hm = self.hm(f)
            j = self.fc(nn.functional.adaptive_avg_pool2d(f, 6).flatten(1)).view(-1, 21, 3)
            return {"joints": j, "palm_joints": j[:, palm], "finger_joints": j[:, finger], "heatmaps": hm,
                    "palm_heatmaps": hm[:, palm], "finger_heatmaps": hm[:, finger]}

    return TinyPose()


def register_tiny() -> str:
    from hpe_train.models.registry import _REGISTRY, register_model

    if TINY not in _REGISTRY:
        register_model(TINY, build_tiny_pose, input_shape=(1, 96, 96), task="pose", description="test stand-in")
    return TINY


@pytest.fixture
def tiny_model() -> str:
    import torch

    torch.set_num_threads(1)
    return register_tiny()


@pytest.fixture(scope="session")
def hand_frame():
    """One fake frame: (depth (240, 320) mm, joints (21, 3) mm y down)."""
    j = fake_hand(np.random.default_rng(3))
    return render_depth(j), j
