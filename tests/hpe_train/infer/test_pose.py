"""The network pose estimator: mirrored left hands, robust CoM, each failure with its reason."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.camera import Intrinsics
from hpe_train.infer.pose import FAILURES, NetworkPoseEstimator, mirror_intrinsics, robust_com


@pytest.fixture(scope="module")
def est(ckpts):
    return NetworkPoseEstimator(ckpts["pose"])


def test_a_left_hand_is_the_mirrored_right_hand(est, right_hand):
    """The mirror image of a right hand, called left, must give the mirrored joints exactly:
    the estimator flips it back, runs the (right-hand) network and negates x."""
    depth, mask, intr, _ = right_hand
    r = est.estimate(depth, mask, intr, "right")
    mirrored = mirror_intrinsics(intr)
    left = est.estimate(depth[:, ::-1], mask[:, ::-1], mirrored, "left")
    assert r.failure is None and left.failure is None
    assert r.joints_mm.shape == (21, 3) and r.joints_px.shape == (21, 2)
    np.testing.assert_allclose(left.joints_mm, r.joints_mm * [-1, 1, 1], atol=1e-3)
    np.testing.assert_allclose(left.joints_px[:, 0], intr.width - 1 - r.joints_px[:, 0], atol=1e-3)
    np.testing.assert_allclose(left.joints_px[:, 1], r.joints_px[:, 1], atol=1e-3)
    assert left.pixels == r.pixels == int(mask.sum()) and 0 <= r.score <= 1
    # Not the same as feeding the left hand unmirrored: the network would see a left hand.
    unmirrored = est.estimate(depth[:, ::-1], mask[:, ::-1], mirrored, "right")
    assert np.abs(unmirrored.joints_mm - left.joints_mm).max() > 1.0


def test_joints_project_to_their_pixels(est, right_hand):
    depth, mask, intr, _ = right_hand
    r = est.estimate(depth, mask, intr, "right")
    np.testing.assert_allclose(r.joints_px, intr.project(r.joints_mm), atol=1e-6)
    # An untrained network still predicts near the CoM: joints lie within the 175 mm cube.
    com = np.asarray(r.extra["com_mm"])
    assert np.abs(r.joints_mm - com).max() <= 87.5 * np.sqrt(3) + 1e-6


def test_robust_com_stays_on_the_hand(right_hand):
    depth, mask, intr, joints = right_hand
    mm = np.where(mask, np.nan_to_num(depth) * 1000.0, 0.0).astype(np.float32)
    clean = robust_com(mm, intr)
    assert clean is not None and np.linalg.norm(clean - joints.mean(0)) < 30.0
    # A strip 40 cm behind the hand with a third as many pixels as the hand (an arm, a body edge
    # in the mask) pulls a plain mean far off; the robust CoM stays.
    bad = mm.copy()
    n = int(mask.sum()) // 3
    bad[236:240, :n // 4] = 820.0
    rob = robust_com(bad, intr)
    vs, us = np.nonzero(bad > 150)
    z = bad[vs, us]
    plain = np.array([((us - intr.cx) * z / intr.fx).mean(), ((vs - intr.cy) * z / intr.fy).mean(), z.mean()])
    assert np.linalg.norm(rob - clean) < 5.0 < np.linalg.norm(plain - clean)


def test_each_failure_gives_its_reason(est, right_hand):
    depth, mask, intr, _ = right_hand
    assert est.estimate(depth, np.zeros_like(mask), intr, "right").failure == "no_hand"
    # The hand's pixels hold no valid depth: no centre of mass.
    holes = depth.copy()
    holes[mask] = np.nan
    r = est.estimate(holes, mask, intr, "right")
    assert r.failure == "com_invalid" and r.joints_mm is None and r.pixels == int(mask.sum())
    # The same hand shifted so that most of it lies beyond the left image edge.
    ys, xs = np.nonzero(mask)
    shift = int(xs.min()) + (int(xs.max()) - int(xs.min())) * 2 // 3
    d2, m2 = np.full_like(depth, np.nan), np.zeros_like(mask)
    d2[:, :depth.shape[1] - shift], m2[:, :mask.shape[1] - shift] = depth[:, shift:], mask[:, shift:]
    assert est.estimate(d2, m2, intr, "right").failure == "hand_at_border"
    # A mask of scattered single pixels: a valid CoM but an almost empty crop.
    sparse = np.zeros_like(mask)
    sparse[ys[::40], xs[::40]] = True
    assert est.estimate(depth, sparse, intr, "right").failure == "crop_empty"
    assert est.estimate(depth, mask, None, "right").failure == "bad_input"
    assert est.estimate(depth, mask[:-1], intr, "right").failure == "bad_input"
    assert set(FAILURES) >= {"no_hand", "com_invalid", "hand_at_border", "crop_empty"}


def test_mirror_intrinsics_maps_pixels():
    k = Intrinsics(500.0, 500.0, 300.0, 240.0, 640, 480)
    p = np.array([[30.0, -20.0, 400.0]])
    m = mirror_intrinsics(k)
    assert m.project(p * [-1, 1, 1])[0, 0] == pytest.approx(639 - k.project(p)[0, 0])
