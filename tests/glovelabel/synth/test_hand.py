"""Articulated SDF hand model: kinematics, parameter mapping, SDF and normals."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.synth import (
    JOINT_NAMES,
    N_DOF,
    PALM_JOINTS,
    PARENTS,
    HandShape,
    forward_kinematics,
    hand_geometry,
    hand_sdf,
    rest_pose,
    sdf_normals,
    theta_from,
    theta_to_degrees,
)


def _random_thetas(n, seed=0):
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 1.0, (n, N_DOF))
    t[:, 0:3] = rng.uniform([-0.2, -0.2, 0.3], [0.2, 0.2, 1.0], (n, 3))
    return t


def _bone_lengths(j):
    return np.linalg.norm(j[1:] - j[np.asarray(PARENTS[1:])], axis=1)


def test_fk_shape_names_and_wrist_position():
    theta = rest_pose((0.05, -0.02, 0.6))
    j = forward_kinematics(theta)
    assert j.shape == (21, 3) and j.dtype == np.float64 and np.all(np.isfinite(j))
    assert len(JOINT_NAMES) == 21 and JOINT_NAMES[17] == "thumb_mcp" and JOINT_NAMES[4] == "index_tip"
    assert PALM_JOINTS == (0, 1, 5, 9, 13, 17)
    np.testing.assert_allclose(j[0], [0.05, -0.02, 0.6])


def test_rest_pose_looks_like_an_open_left_hand_facing_the_camera():
    j = forward_kinematics(rest_pose((0.0, 0.0, 0.5)))
    # Fingers point up the image (y down) and the thumb is on the image's right for a left hand.
    assert np.all(j[[4, 8, 12, 16], 1] < -0.14)
    assert j[20, 0] > j[4, 0] > j[8, 0] > j[12, 0] > j[16, 0]
    # Middle finger tip ~18 cm from the wrist for the default adult shape.
    assert 0.16 < np.linalg.norm(j[8] - j[0]) < 0.21


def test_bone_lengths_do_not_change_with_articulation():
    shape = HandShape.default()
    ref = _bone_lengths(forward_kinematics(rest_pose(), shape))
    for th in _random_thetas(20):
        for side in ("left", "right"):
            np.testing.assert_allclose(_bone_lengths(forward_kinematics(th, shape, side)), ref, atol=1e-12)
    # The phalanx lengths are the shape's bone lengths exactly.
    np.testing.assert_allclose(ref[1:4], shape.bone_lengths[0])
    np.testing.assert_allclose(ref[17:20], shape.bone_lengths[4])


def test_right_hand_is_the_mirrored_left_hand():
    for th in _random_thetas(5, seed=1):
        geo_l = hand_geometry(th, side="left")
        geo_r = hand_geometry(th, side="right")
        # In the canonical frame the right joints are the left ones with x negated ...
        mirrored = (geo_l.joints - geo_l.origin) @ geo_l.to_camera @ np.diag([-1.0, 1.0, 1.0])
        # (to_canonical maps into the left model's frame, undoing the mirror)
        np.testing.assert_allclose(geo_r.to_canonical(geo_r.joints), geo_l.joints_canonical, atol=1e-12)
        # ... and in camera space too; the wrist is shared.
        np.testing.assert_allclose(geo_r.joints, geo_r.origin + mirrored @ geo_l.to_camera.T, atol=1e-12)
        # The SDF is mirrored accordingly: a point and its mirror image have the same distance.
        rng = np.random.default_rng(2)
        p = geo_l.joints[rng.integers(0, 21, 200)] + rng.normal(0, 0.02, (200, 3))
        p_can = geo_l.to_canonical(p) * [-1, 1, 1]
        p_r = geo_l.origin + p_can @ geo_l.to_camera.T
        np.testing.assert_allclose(hand_sdf(p_r, th, side="right"), hand_sdf(p, th, side="left"), atol=1e-12)
    j_r = forward_kinematics(rest_pose(), side="right")
    assert j_r[20, 0] < j_r[16, 0]  # right hand at rest: thumb on the image's left


def test_parameters_clip_to_unit_range():
    th = _random_thetas(1, seed=3)[0]
    wild = th.copy()
    wild[3:] = np.where(np.arange(23) % 2 == 0, 1.7, -0.4)
    clipped = th.copy()
    clipped[3:] = np.where(np.arange(23) % 2 == 0, 1.0, 0.0)
    np.testing.assert_array_equal(forward_kinematics(wild), forward_kinematics(clipped))


def test_theta_from_round_trips_degrees():
    fingers = np.array([[30, 5, 40, 20], [10, 0, 90, 45], [0, -10, 0, 0], [80, 15, 100, 80], [20, 10, 30, 40.0]])
    th = theta_from((0.1, 0.0, 0.7), (10.0, -20.0, 30.0), fingers)
    pos, rot, fd = theta_to_degrees(th)
    np.testing.assert_allclose(pos, [0.1, 0.0, 0.7])
    np.testing.assert_allclose(rot, [10, -20, 30])
    np.testing.assert_allclose(fd, fingers)
    assert np.all((th[3:] >= 0) & (th[3:] <= 1))


def test_flexion_bends_fingers_towards_the_palm():
    open_ = forward_kinematics(theta_from((0, 0, 0.5), (0, 0, 0), np.zeros((5, 4))))
    fist = forward_kinematics(theta_from((0, 0, 0.5), (0, 0, 0), [[80, 0, 100, 70]] * 4 + [[0, 0, 0, 0]]))
    # Palm faces the camera (-z): flexed fingers come towards the camera and curl back to the palm.
    for tip in (4, 8, 12, 16):
        assert fist[tip - 2, 2] < open_[tip - 2, 2] - 0.03  # pip, 80 deg at the mcp
        assert fist[tip, 2] < open_[tip, 2]
        assert np.linalg.norm(fist[tip] - fist[0]) < 0.6 * np.linalg.norm(open_[tip] - open_[0])


def test_sdf_negative_at_joints_positive_far_away():
    for th in _random_thetas(5, seed=4):
        for side in ("left", "right"):
            j = forward_kinematics(th, side=side)
            d = hand_sdf(j, th, side=side)
            assert np.all(d < 0), d  # every joint centre, tips included, lies inside the hand
            far = j[0] + np.array([[0.5, 0, 0], [0, 0.5, 0], [0, 0, -0.5], [0.3, 0.3, 0.3]])
            assert np.all(hand_sdf(far, th, side=side) > 0.2)
    # Inside a finger the depth of a joint is about the finger radius.
    th = rest_pose()
    r_mid = HandShape.default().joint_radii[1][1]
    assert hand_sdf(forward_kinematics(th)[[6]], th)[0] == pytest.approx(-r_mid, abs=1e-3)


def test_sdf_is_a_distance_near_the_surface():
    # |grad| ~ 1 (a true distance field, not just a sign) at random points around the hand.
    th = _random_thetas(1, seed=5)[0]
    rng = np.random.default_rng(5)
    j = forward_kinematics(th)
    p = j[rng.integers(0, 21, 500)] + rng.normal(0, 0.015, (500, 3))
    eps = 1e-5
    g = np.stack([(hand_sdf(p + e, th) - hand_sdf(p - e, th)) / (2 * eps) for e in np.eye(3) * eps], axis=1)
    gn = np.linalg.norm(g, axis=1)
    assert np.all(np.isfinite(gn))
    assert np.median(gn) == pytest.approx(1.0, abs=0.02) and gn.max() < 1.1


def test_normals_unit_and_outward():
    th = _random_thetas(1, seed=6)[0]
    rng = np.random.default_rng(6)
    j = forward_kinematics(th)
    p = j[rng.integers(0, 21, 300)] + rng.normal(0, 0.02, (300, 3))
    p = p[np.abs(hand_sdf(p, th)) < 0.01]
    n = sdf_normals(p, th)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
    # Outward: a small step along the normal increases the distance.
    d0 = hand_sdf(p, th)
    assert np.all(hand_sdf(p + 1e-4 * n, th) > d0)


def test_shape_sampling_and_scaling():
    rng = np.random.default_rng(7)
    shapes = [HandShape.sample(rng) for _ in range(10)]
    lengths = np.array([_bone_lengths(forward_kinematics(rest_pose(), s)).sum() for s in shapes])
    base = _bone_lengths(forward_kinematics(rest_pose())).sum()
    assert np.all((lengths > 0.7 * base) & (lengths < 1.3 * base)) and np.std(lengths) > 0.01 * base
    s2 = HandShape.default().scaled(1.1)
    np.testing.assert_allclose(_bone_lengths(forward_kinematics(rest_pose(), s2)),
                               1.1 * _bone_lengths(forward_kinematics(rest_pose())), rtol=1e-12)
    assert s2.palm_width == pytest.approx(1.1 * HandShape.default().palm_width)
    with pytest.raises(ValueError):
        HandShape.default().scaled(-1)


def test_bad_theta_is_rejected():
    with pytest.raises(ValueError, match="shape"):
        forward_kinematics(np.zeros(25))
    bad = rest_pose()
    bad[4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        hand_sdf(np.zeros((1, 3)), bad)
    with pytest.raises(ValueError, match="side"):
        forward_kinematics(rest_pose(), side="both")


def test_sdf_handles_many_points_in_chunks():
    th = rest_pose()
    p = np.random.default_rng(8).uniform(-0.15, 0.15, (100_000, 3)) + [0, -0.08, 0.5]
    d = hand_sdf(p, th)
    assert d.shape == (100_000,) and np.all(np.isfinite(d))
    np.testing.assert_array_equal(d[:1000], hand_sdf(p[:1000], th))
    assert (d < 0).mean() > 0.005  # some of the box is inside the hand


def test_sampled_shapes_are_valid_hands():
    rng = np.random.default_rng(10)
    for k in range(30):
        shape = HandShape.sample(rng, variation=0.12)
        th = _random_thetas(1, seed=100 + k)[0]
        geo = hand_geometry(th, shape)
        seg = np.linalg.norm(geo.cone_b - geo.cone_a, axis=1)
        assert np.all(geo.cone_ra > 0.004) and np.all(geo.cone_rb > 0.004)
        assert np.all(np.abs(geo.cone_ra - geo.cone_rb) < seg)  # the rounded-cone SDF's validity condition
        assert np.all(hand_sdf(geo.joints, th, shape) < 0)
        assert 0.06 < shape.palm_width < 0.10 and shape.palm_wrist_width < shape.palm_width
