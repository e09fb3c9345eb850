"""The batched model equals glovelabel.synth.hand; the penalty of eq. 6 and the extra terms."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.synth.hand import forward_kinematics, hand_geometry, hand_sdf, rest_pose
from hpe_train.fit.model import FitModel
from hpe_train.fit.penalty import Objective, Weights


def _thetas(n, seed=0):
    rng = np.random.default_rng(seed)
    t = rng.random((n, 26))
    t[:, :3] = rng.normal(0, 0.05, (n, 3)) + [0, 0, 0.5]
    return t


def test_batched_pose_and_sdf_match_hand_py():
    m = FitModel()
    th = _thetas(6)
    posed = m.pose(th)
    pts = np.random.default_rng(1).normal(0, 0.05, (300, 3)) + [0, 0, 0.5]
    d = m.sdf(pts, posed)
    for i in range(len(th)):
        np.testing.assert_allclose(posed.joints_camera()[i], forward_kinematics(th[i]), atol=1e-12)
        np.testing.assert_allclose(posed.to_camera[i], hand_geometry(th[i]).to_camera, atol=1e-12)
        np.testing.assert_allclose(d[i], hand_sdf(pts, th[i]), atol=2e-7)  # float32 cones


def _surface_points(theta, n=400, seed=0):
    """Points on the model's surface: random points projected along the SDF gradient."""
    rng = np.random.default_rng(seed)
    j = forward_kinematics(theta)
    p = j[rng.integers(0, 21, n)] + rng.normal(0, 0.01, (n, 3))
    for _ in range(30):
        d = hand_sdf(p, theta)
        eps = 1e-5
        g = np.stack([(hand_sdf(p + e, theta) - d) / eps for e in np.eye(3) * eps], axis=1)
        p = p - d[:, None] * g / np.linalg.norm(g, axis=1, keepdims=True) ** 2
    return p


def test_penalty_zero_on_surface_and_grows_off_it():
    theta = rest_pose((0.0, 0.0, 0.5))
    pts = _surface_points(theta)
    obj = Objective(FitModel(), pts)
    assert obj(theta[None])[0] < 1e-3                     # mm: on the surface
    normals = np.random.default_rng(2).normal(size=pts.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    prev = obj(theta[None])[0]
    for off in (0.002, 0.005, 0.01):
        moved = theta.copy()
        moved[0] += off                                    # the model moves away from its cloud
        v = obj(moved[None])[0]
        assert v > prev
        prev = v
    # The staged evaluator agrees with the exact penalty at the start pose.
    for idx in ((0, 1, 2), (3, 4, 5), (6, 7, 8, 9), tuple(range(26))):
        assert obj.stage(theta, idx)(theta[None])[0] == pytest.approx(obj(theta[None])[0], abs=1e-6)


def test_stage_evaluator_bounds_and_matches_near_start():
    theta = rest_pose((0.0, 0.0, 0.5))
    pts = _surface_points(theta, 200)
    obj = Objective(FitModel(), pts)
    th = np.repeat(theta[None], 5, axis=0)
    th[:, 10:14] += np.linspace(0, 0.05, 5)[:, None]         # the middle finger moves
    fast = obj.stage(theta, (10, 11, 12, 13))(th)
    exact = obj(th)
    assert np.all(fast >= exact - 1e-6)                     # a min over fewer cones
    np.testing.assert_allclose(fast[:2], exact[:2], atol=0.05)


def test_extra_terms():
    m = FitModel()
    theta = rest_pose((0.0, 0.0, 0.5))
    obj = Objective(m, _surface_points(theta, 100), Weights(intersection=1.0, smooth=1.0), prev=theta)
    assert obj(theta[None])[0] < 1e-3                       # no overlap, no motion at rest
    crossed = theta.copy()
    crossed[7] = 0.0                                        # index abducted towards the middle finger
    crossed[11] = 1.0                                       # and the middle finger towards the index
    b = obj.breakdown(crossed)
    assert b["intersection"] > 0 and b["smooth"] > 0


def test_stage_evaluators_with_every_term_match_the_exact_penalty(clean_frame):
    """Rigid, finger and full stages (extra terms on, silhouette, previous frame): equal to the
    exact penalty at the start, never below it nearby, and the same on two threads."""
    import cv2

    from hpe_train.fit.cloud import hand_cloud
    from hpe_train.fit.penalty import FingerStage, FullStage, RigidStage, Silhouette
    depth, mask, intr = clean_frame
    pts = hand_cloud(depth, mask, intr).points
    sil = Silhouette(cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3),
                     intr.fx, intr.fy, intr.cx, intr.cy, False)
    theta = rest_pose(pts.mean(axis=0) + [0.0, 0.05, 0.01])
    theta[6:] = 0.4
    obj = Objective(FitModel(), pts, Weights(intersection=1.0, smooth=2.0, silhouette=0.5), prev=theta + 0.02,
                    silhouette=sil)
    rng = np.random.default_rng(3)
    for idx, kind in (((0, 1, 2), RigidStage), ((3, 4, 5), RigidStage), ((14, 15, 16, 17), FingerStage),
                      (tuple(range(26)), FullStage)):
        ev = obj.stage(theta, idx)
        assert type(ev) is kind
        th = np.repeat(theta[None], 9, axis=0)
        th[1:, list(idx)] += rng.uniform(-0.03, 0.03, (8, len(idx)))
        exact, fast = obj(th), ev(th)
        assert fast[0] == pytest.approx(exact[0], abs=1e-4)
        assert np.all(fast >= exact - 1e-4)
        obj.threads = 2
        np.testing.assert_allclose(ev(th), fast, rtol=0, atol=1e-9)
        obj.threads = 1
    b = obj.breakdown(theta)
    assert b["smooth"] > 0 and b["silhouette"] >= 0
