"""Pose shards cut out of rendered recordings (hpe_train.pose.scenedata): mirroring, shards, mix."""

import numpy as np
import pytest

from glovelabel.errors import ShardError
from glovelabel.synth.scene import DEFAULT_INTRINSICS, SyntheticSequence
from hpe_train.pose.scenedata import hand_frame, mix, render_pose_shards
from hpe_train.pose.shards import PoseShard, open_dataset_dir

INTR = DEFAULT_INTRINSICS.resized(320, 240)


@pytest.fixture(scope="module")
def frame():
    return next(iter(SyntheticSequence("easy", 5, 1, INTR)))


def _on_mask(joints_mm, depth_mm, intr) -> float:
    """Fraction of the wrist + palm joints (0, 1, 5, 9, 13, 17) projecting onto hand pixels (3 px slack)."""
    import cv2

    grown = cv2.dilate((depth_mm > 0).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    uv = np.rint(intr.project(joints_mm[[0, 1, 5, 9, 13, 17]])).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < intr.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intr.height)
    return float(np.mean([grown[v, u] for u, v in uv[inside]])) if inside.any() else 0.0


def test_left_hand_mirrored_onto_a_right_one(frame):
    assert frame.visible["left"] and frame.visible["right"]
    d, j = hand_frame(frame.depth, frame.labels, frame.joints["left"], "left")
    assert d.shape == (240, 320) and d.dtype == np.float32 and np.isfinite(d).all()
    mask = (frame.labels == 1) & np.isfinite(frame.depth)
    assert np.array_equal(d > 0, mask[:, ::-1])  # the image is flipped
    assert np.allclose(j[:, 0], -frame.joints["left"][:, 0] * 1000, atol=1e-3)  # and x negated
    assert np.allclose(j[:, 1:], frame.joints["left"][:, 1:] * 1000, atol=1e-3)
    assert _on_mask(j, d, INTR) >= 0.8  # the mirrored joints still lie on the mirrored hand
    d2, j2 = hand_frame(frame.depth, frame.labels, frame.joints["right"], "right")
    assert np.array_equal(d2 > 0, (frame.labels == 2) & np.isfinite(frame.depth))
    assert _on_mask(j2, d2, INTR) >= 0.8
    assert hand_frame(frame.depth, np.zeros_like(frame.labels), frame.joints["left"], "left") is None


def test_render_shards_and_mix(tmp_path):
    paths = render_pose_shards(tmp_path / "scenes", recordings=2, frames=3, seed=5000, progress=False)
    shards = open_dataset_dir(tmp_path / "scenes")
    assert [p.name for p in paths] == ["S0.h5", "S1.h5"] and set(shards) == {"S0", "S1"}
    s = PoseShard(paths[0])
    assert 1 <= s.n <= 6 and s.joints.shape == (s.n, 21, 3) and np.isfinite(s.joints).all()
    assert set(s.gesture_names) == {"left-mirrored", "right"}
    for i in range(s.n):
        d = s.depth_mm(i)
        assert (d > 0).sum() >= 150 and np.linalg.norm(s.com[i] - s.joints[i].mean(0)) < 120
    before = paths[0].stat().st_mtime_ns
    render_pose_shards(tmp_path / "scenes", recordings=2, frames=3, seed=5000, progress=False)
    assert paths[0].stat().st_mtime_ns == before  # a rerun keeps what is there
    mixed = open_dataset_dir(mix(tmp_path / "mix", [tmp_path / "scenes"]))
    assert set(mixed) == {"S0", "S1"} and mixed["S0"].n == s.n
    with pytest.raises(ShardError, match="two shards"):
        mix(tmp_path / "mix2", [tmp_path / "scenes", tmp_path / "mix"])
    assert not (tmp_path / "mix2").exists()  # refused before anything was written
