"""The estimator interface: results, right-hand mirroring, determinism, failure reasons."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.synth import HandInstance, Scene, render
from glovelabel.synth.hand import HandShape, forward_kinematics
from hpe_train.fit import FAILURES, FitConfig, PSOEstimator
from hpe_train.fit.estimator import model_to_side_theta
from hpe_train.fit.pso import thesis_schedule

FAST = dict(schedule=thesis_schedule(iterations=5, all_iterations=0), scale=1.0)


def test_estimate_result_shapes_and_units(clean_frame, true_theta):
    depth, mask, intr = clean_frame
    est = PSOEstimator(FitConfig(**FAST, refine_iterations=5))
    e = est.estimate(depth, mask, intr, "left")
    assert e.failure is None and e.hand == "left"
    assert e.joints_mm.shape == (21, 3) and e.joints_px.shape == (21, 2)
    assert 0.0 <= e.score <= 1.0 and e.pixels == int((mask & np.isfinite(depth)).sum())
    gt = forward_kinematics(true_theta) * 1000.0
    assert np.linalg.norm(e.joints_mm - gt, axis=1).mean() < 40.0   # mm, from the rest pose
    np.testing.assert_allclose(e.joints_px, intr.project(e.joints_mm), atol=1e-9)
    np.testing.assert_allclose(forward_kinematics(e.params) * 1000.0, e.joints_mm, atol=1e-6)


def test_right_hand_is_mirrored_onto_the_model(true_theta):
    rng = np.random.default_rng(0)
    t = true_theta.copy()
    t[3:] = rng.random(23)
    shape = HandShape.default().scaled(1.1)
    right = model_to_side_theta(t, "right", 1.1)
    jr = forward_kinematics(right, shape, "right")
    jl = forward_kinematics(t) * 1.1 * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(jr, jl, atol=1e-12)


def test_right_hand_fit(clean_frame, true_theta):
    from tests.hpe_train.fit.conftest import INTR
    r = render(Scene(hands=(HandInstance(theta=tuple(true_theta), side="right"),)), INTR, want_color=False)
    e = PSOEstimator(FitConfig(**FAST, refine_iterations=5)).estimate(r.depth, r.labels == 2, INTR, "right")
    assert e.failure is None
    gt = forward_kinematics(true_theta, side="right") * 1000.0
    assert np.linalg.norm(e.joints_mm[0] - gt[0]) < 40.0              # wrist, mm


def test_same_seed_same_result(clean_frame):
    depth, mask, intr = clean_frame
    runs = []
    for seed in (3, 3, 4):
        est = PSOEstimator(FitConfig(**FAST, seed=seed))
        runs.append([est.estimate(depth, mask, intr, "left").joints_mm for _ in range(2)])
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert not np.array_equal(runs[0][1], runs[2][1])


def test_reset_restarts_the_sequence(clean_frame):
    depth, mask, intr = clean_frame
    est = PSOEstimator(FitConfig(**FAST))
    first = est.estimate(depth, mask, intr, "left").joints_mm
    est.estimate(depth, mask, intr, "left")
    est.reset()
    np.testing.assert_array_equal(est.estimate(depth, mask, intr, "left").joints_mm, first)


def test_scale_is_estimated_per_sequence(true_theta):
    from tests.hpe_train.fit.conftest import INTR
    shape = HandShape.default().scaled(1.12)
    r = render(Scene(hands=(HandInstance(theta=tuple(true_theta), shape=shape),)), INTR, want_color=False)
    found = {}
    for w in (0.0, 3.0):
        cfg = FitConfig(schedule=thesis_schedule(iterations=5, all_iterations=0), scale_frames=1, scale_silhouette=w)
        est = PSOEstimator(cfg)
        est.estimate(r.depth, r.labels == 1, INTR, "left")
        found[w] = est.scale("left")
    # Coarse on one frame after a 5-iteration fit: the data term alone overshoots (a larger
    # hand covers more of the cloud); the silhouette in the criterion pulls it down, here below
    # the truth (docs/fit.md measures both on the benchmark's sequences).
    assert 1.12 <= found[0.0] <= 1.28
    assert 0.85 <= found[3.0] < found[0.0]


@pytest.mark.parametrize("case, reason", [
    ("no_intrinsics", "no_intrinsics"),
    ("empty", "no_hand_pixels"),
    ("few", "too_few_points"),
    ("nan_depth", "too_few_points"),
    ("shape", "bad_input"),
    ("side", "bad_input"),
])
def test_failure_reasons(clean_frame, case, reason):
    depth, mask, intr = clean_frame
    side = "left"
    if case == "no_intrinsics":
        intr = None
    elif case == "empty":
        mask = np.zeros_like(mask)
    elif case == "few":
        m2 = np.zeros_like(mask)
        ii, jj = np.nonzero(mask)
        m2[ii[:5], jj[:5]] = True
        mask = m2
    elif case == "nan_depth":
        depth = np.full_like(depth, np.nan)
    elif case == "shape":
        mask = mask[:-1]
    elif case == "side":
        side = "both"
    e = PSOEstimator(FitConfig(**FAST)).estimate(depth, mask, intr, side)
    assert e.failure == reason and reason in FAILURES
    assert e.joints_mm is None and e.joints_px is None
