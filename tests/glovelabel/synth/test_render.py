"""Renderer: depth on the true hand SDF, labels vs depth, occlusion, primitives, determinism."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from glovelabel.camera import Intrinsics
from glovelabel.synth import (
    Box,
    Capsule,
    Ellipsoid,
    HandInstance,
    HandShape,
    Light,
    Material,
    Plane,
    RoundedCone,
    Scene,
    Sphere,
    euler_rotation,
    hand_geometry,
    hand_sdf,
    hand_sdf_geometry,
    render,
    sdf_normals,
    sdf_penalty,
    theta_from,
)
from glovelabel.masks import fill_holes
from glovelabel.synth.hand import DUMMY_CONE, hand_sdf_candidates, sd_round_cone

INTR = Intrinsics(237.5, 237.5, 159.5, 119.5, 320, 240)  # a 640x480 Kinect-like camera at half size


def _two_hand_scene(light=None):
    left = HandInstance(theta_from((-0.09, 0.04, 0.55), (0, 20, 10)), side="left", glove_rgb=(30, 200, 60))
    right = HandInstance(theta_from((0.08, 0.05, 0.50), (10, -25, -10), [[40, 0, 60, 30]] * 4 + [[30, 0, 30, 30]]),
                         shape=HandShape.default().scaled(0.93), side="right", glove_rgb=(200, 40, 160))
    prims = (
        Plane((0, 0, 1.3), (0, 0, -1), (170, 160, 150)),
        Capsule((-0.09, 0.05, 0.56), (-0.12, 0.30, 0.62), 0.028),
        RoundedCone((0.08, 0.06, 0.51), (0.13, 0.30, 0.60), 0.026, 0.035),
        Ellipsoid((0.0, -0.25, 1.0), (0.08, 0.11, 0.09)),
        Box((0.22, 0.12, 0.9), (0.05, 0.08, 0.05), euler_rotation(10, 30, 0), 0.01),
        Sphere((-0.22, -0.1, 0.8), 0.06, (200, 50, 50)),
    )
    return Scene((left, right), prims, light or Light())


@pytest.fixture(scope="module")
def two_hands():
    scene = _two_hand_scene()
    return scene, render(scene, INTR, want_normals=True)


def test_output_types_and_shapes(two_hands):
    scene, r = two_hands
    assert r.depth.shape == (240, 320) and r.depth.dtype == np.float32
    assert r.labels.shape == (240, 320) and r.labels.dtype == np.uint8
    assert r.color.shape == (240, 320, 3) and r.color.dtype == np.uint8
    assert r.normals.shape == (240, 320, 3) and r.object_ids.dtype == np.int16
    assert set(np.unique(r.labels)) == {0, 1, 2}
    assert sorted(r.joints) == ["left", "right"] and r.joints["left"].shape == (21, 3)
    for side, j in r.joints.items():
        np.testing.assert_allclose(r.joints_uv[side], INTR.project(j))


def test_hand_depth_lies_on_the_hand_surface(two_hands):
    scene, r = two_hands
    pts = INTR.backproject(r.depth)
    for hand in scene.hands:
        m = r.labels == hand.label
        assert m.sum() > 1500  # each hand covers a real area at 320x240
        d = hand_sdf(pts[m], np.asarray(hand.theta), hand.shape, hand.side)
        assert np.all(np.isfinite(d))
        assert np.abs(d).max() < 1e-3, np.abs(d).max()
        assert np.median(np.abs(d)) < 1e-5


def test_labels_agree_with_depth(two_hands):
    scene, r = two_hands
    valid = np.isfinite(r.depth)
    assert np.all(valid[r.labels != 0])
    assert np.all((r.object_ids >= 0) == valid)
    # The label of a pixel is the label of the object the z-buffer kept there.
    n_prim = len(scene.primitives)
    for k, hand in enumerate(scene.hands):
        np.testing.assert_array_equal(r.labels == hand.label, r.object_ids == n_prim + k)
    assert np.all(r.depth[valid] > 0.3) and np.all(r.depth[valid] <= 1.3 + 1e-6)


def test_normals_are_unit_and_face_the_camera(two_hands):
    _, r = two_hands
    valid = np.isfinite(r.depth)
    n = r.normals[valid].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-4)
    rays = INTR.backproject(r.depth)[valid]
    facing = np.einsum("ij,ij->i", n, rays) < 0.05 * np.linalg.norm(rays, axis=1)
    assert facing.mean() > 0.99


def test_hand_in_front_of_plane_and_box_in_front_of_hand():
    th = theta_from((0.0, 0.08, 0.5))
    wall = Plane((0, 0, 0.8), (0, 0, -1))
    alone = render(Scene((HandInstance(th),), (wall,)), INTR, want_color=False)
    hand = alone.labels == 1
    assert hand.sum() > 2000
    assert np.all(alone.depth[hand] < 0.53) and np.all(alone.depth[hand] > 0.42)
    # The wall is exact everywhere else: a fronto-parallel plane has constant z-depth.
    np.testing.assert_allclose(alone.depth[~hand], 0.8, atol=1e-6)
    assert alone.color is None
    # A box between the camera and the palm hides part of the hand: there the label is 0 and
    # the depth is the box's front face.
    box = Box((0.0, 0.02, 0.40), (0.03, 0.03, 0.01), rounding=0.0)
    occl = render(Scene((HandInstance(th),), (wall, box)), INTR, want_color=False)
    hidden = hand & (occl.labels == 0)
    assert hidden.sum() > 200
    np.testing.assert_allclose(occl.depth[hidden], 0.39, atol=1e-6)
    assert np.all(occl.labels[~hand] == 0)
    # Put the box behind the hand instead: the hand is untouched.
    behind = render(Scene((HandInstance(th),), (wall, Box((0.0, 0.02, 0.60), (0.03, 0.03, 0.01)))), INTR,
                    want_color=False)
    np.testing.assert_array_equal(behind.labels == 1, hand)
    np.testing.assert_array_equal(behind.depth[hand], alone.depth[hand])


def test_nearer_hand_occludes_the_other():
    far = HandInstance(theta_from((0.0, 0.08, 0.60)), side="left")
    near = HandInstance(theta_from((0.02, 0.08, 0.45), (0, 180, 0)), side="right")
    r_far = render(Scene((far,), ()), INTR, want_color=False)
    r_both = render(Scene((far, near), ()), INTR, want_color=False)
    overlap = (r_far.labels == 1) & (r_both.labels == 2)
    assert overlap.sum() > 1000
    assert np.all(r_both.depth[overlap] < r_far.depth[overlap])
    still = r_both.labels == 1
    np.testing.assert_array_equal(r_both.depth[still], r_far.depth[still])


def test_analytic_primitive_depths_are_exact():
    intr = INTR
    sph = Sphere((0.0, 0.0, 0.7), 0.1)
    ell = Ellipsoid((0.15, 0.0, 0.8), (0.05, 0.08, 0.03))
    cap = Capsule((-0.2, -0.1, 0.6), (-0.2, 0.1, 0.6), 0.03)
    r = render(Scene((), (sph, ell, cap)), intr, want_color=False)
    i, j = 120, 160  # the principal point looks straight at the sphere centre (cx, cy = 159.5, 119.5)
    z = r.depth[i, j]
    x, y = (j - intr.cx) * z / intr.fx, (i - intr.cy) * z / intr.fy
    assert np.hypot(np.hypot(x, y), z - 0.7) == pytest.approx(0.1, abs=1e-6)
    pts = intr.backproject(r.depth)
    on_ell = r.object_ids == 1
    q = (pts[on_ell] - [0.15, 0.0, 0.8]) / [0.05, 0.08, 0.03]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    on_cap = r.object_ids == 2
    radial = np.hypot(pts[on_cap][:, 0] + 0.2, pts[on_cap][:, 2] - 0.6)
    inside_body = np.abs(pts[on_cap][:, 1]) < 0.1
    np.testing.assert_allclose(radial[inside_body], 0.03, atol=1e-5)
    assert r.labels.max() == 0


def test_sdf_primitives_depth_on_their_surface():
    cone = RoundedCone((0.0, -0.05, 0.6), (0.05, 0.1, 0.65), 0.02, 0.035)
    box = Box((-0.12, 0.0, 0.7), (0.04, 0.06, 0.03), euler_rotation(20, 35, 10), rounding=0.01)
    r = render(Scene((), (cone, box)), INTR, want_color=False)
    pts = INTR.backproject(r.depth)
    for k, prim in enumerate((cone, box)):
        m = r.object_ids == k
        assert m.sum() > 300
        assert np.abs(prim.sdf(pts[m])).max() < 1e-4


def test_hand_leaving_the_image_and_hand_behind_the_camera():
    th = theta_from((0.26, 0.0, 0.4))  # about half of the hand is right of the image
    r = render(Scene((HandInstance(th, side="right"),), ()), INTR, want_color=True)
    m = r.labels == 2
    assert 100 < m.sum() and m[:, -1].any()
    assert np.abs(hand_sdf(INTR.backproject(r.depth)[m], th, side="right")).max() < 1e-3
    assert r.joints_uv["right"][:, 0].max() > INTR.width  # some joints project outside
    behind = render(Scene((HandInstance(theta_from((0.0, 0.0, -0.5))),), ()), INTR)
    assert np.all(np.isnan(behind.depth)) and behind.labels.max() == 0


def test_shading_uses_glove_colour_and_light():
    _, r = (None, None)
    scene = _two_hand_scene()
    r = render(scene, INTR)
    left = r.color[r.labels == 1].astype(float)
    right = r.color[r.labels == 2].astype(float)
    # Green glove: G dominates; magenta glove: R and B dominate.
    assert np.mean(left[:, 1] > left[:, 0]) > 0.95 and np.mean(left[:, 1] > left[:, 2]) > 0.95
    assert np.mean(right[:, 0] > right[:, 1]) > 0.95 and np.mean(right[:, 2] > right[:, 1]) > 0.95
    # Lambert: surfaces facing the light are brighter than those facing away.
    ndl = r.normals[r.labels == 1] @ np.asarray(scene.light.direction)
    g = left[:, 1]
    assert g[ndl > 0.8].mean() > g[ndl < 0.2].mean() + 40
    # A darker light darkens the image.
    dim = render(_two_hand_scene(Light(ambient=0.1, diffuse_intensity=0.3)), INTR)
    assert dim.color.astype(float).mean() < 0.6 * r.color.astype(float).mean()


def test_rendering_is_deterministic(two_hands):
    scene, r = two_hands
    r2 = render(scene, INTR, want_normals=True)
    for a, b in ((r.depth, r2.depth), (r.labels, r2.labels), (r.color, r2.color), (r.normals, r2.normals)):
        np.testing.assert_array_equal(a, b)


def test_bad_scenes_are_rejected():
    with pytest.raises(ValueError, match="theta"):
        HandInstance(np.zeros(20))
    with pytest.raises(ValueError, match="one hand per side"):
        Scene((HandInstance(theta_from()), HandInstance(theta_from())), ())
    with pytest.raises(TypeError):
        Scene((), ("not a primitive",))
    with pytest.raises(ValueError, match="radius"):
        Sphere((0, 0, 1), -0.1)
    with pytest.raises(ValueError, match="rotation"):
        Box((0, 0, 1), (0.1, 0.1, 0.1), rotation=np.eye(3) * 2)
    with pytest.raises(ValueError, match="0..255"):
        HandInstance(theta_from(), glove_rgb=(0, 300, 0))
    with pytest.raises(ValueError, match="specular"):
        Material(specular=2.0)


def test_rendered_hand_normals_match_sdf_normals(two_hands):
    scene, r = two_hands
    pts = INTR.backproject(r.depth)
    for hand in scene.hands:
        m = r.labels == hand.label
        ref = sdf_normals(pts[m], np.asarray(hand.theta), hand.shape, hand.side)
        cos = np.einsum("ij,ij->i", ref, r.normals[m].astype(np.float64))
        assert np.percentile(cos, 1) > 0.999 and cos.min() > 0.98


def test_candidate_cone_sdf_equals_full_sdf_near_the_surface():
    # The renderer evaluates, per ray, only the cones within 2k of it; check the identity it
    # relies on: dropping cones farther than 2k changes nothing where the SDF is below 0.75k.
    th = theta_from((0.0, 0.0, 0.5), (20, 30, 0), [[30, 10, 40, 20]] * 4 + [[20, 10, 20, 20]])
    geom = hand_geometry(th)
    rng = np.random.default_rng(9)
    p = geom.joints[rng.integers(0, 21, 4000)] + rng.normal(0, 0.015, (4000, 3))
    full = hand_sdf_geometry(p, geom)
    d = sd_round_cone(p, geom.cone_a, geom.cone_b, geom.cone_ra, geom.cone_rb)  # (15, N)
    k = geom.shape.blend_k
    keep = d <= 2 * k
    order = np.argsort(~keep, axis=0, kind="stable")
    lists = np.where(np.take_along_axis(keep, order, axis=0), order, DUMMY_CONE)
    sub = hand_sdf_candidates(p, geom, lists)
    assert np.all(sub >= full - 1e-12)
    near = full < 0.75 * k
    assert near.sum() > 1000 and keep.sum(axis=0).mean() < 8
    np.testing.assert_allclose(sub[near], full[near], atol=1e-12)
    fast = hand_sdf_candidates(p, geom, lists, fast=True)
    np.testing.assert_allclose(fast[near], full[near], atol=1e-6)


def test_no_pixel_misses_a_hand_its_ray_passes_through():
    # A pose with fingers crossing in front of each other at grazing angles: rays that skim
    # one finger (a near miss) before hitting another must still find the second one.
    th = np.array([0.0287, 0.0589, 0.3414, 0.152, 0.59, 0.6962, 0.1365, 0.3126, 0.7159, 0.9011, 0.3417, 0.2389,
                   0.8218, 0.585, 0.4766, 0.2562, 0.0727, 0.0179, 0.58, 0.1911, 0.9755, 0.1075, 0.4521, 0.3947,
                   0.2323, 0.7488])
    intr = INTR.scaled(2.0)
    r = render(Scene((HandInstance(th, side="right"),), ()), intr, want_color=False)
    m = r.labels == 2
    geom = hand_geometry(th, side="right")
    # Every unlabelled pixel enclosed by the hand or touching it: sample its ray densely.
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    check = (fill_holes(m).astype(bool) | cv2.dilate(m.astype(np.uint8), cross, iterations=2).astype(bool)) & ~m
    ci, cj = np.nonzero(check)
    assert len(ci) > 500
    zj = geom.joints[:, 2]
    zs = np.arange(zj.min() - 0.03, zj.max() + 0.03, 5e-4)
    rays = np.stack([(cj - intr.cx) / intr.fx, (ci - intr.cy) / intr.fy, np.ones(len(ci))], axis=1)
    d = hand_sdf_geometry((rays[:, None, :] * zs[None, :, None]).reshape(-1, 3), geom).reshape(len(ci), -1)
    # 0.5 mm sampling slack: a chord thinner than the 0.5 mm sample spacing may be skipped.
    assert d.min(axis=1).min() > -5e-4


def test_projected_joints_land_on_the_rendered_hand():
    # Open hand facing the camera: every joint (tips included) lies inside the finger or palm
    # it belongs to, so its projection must fall on a pixel of that hand, for either side.
    for side, label in (("left", 1), ("right", 2)):
        th = theta_from((0.01, 0.07, 0.5), (0, 0, 5), np.zeros((5, 4)))
        r = render(Scene((HandInstance(th, side=side),), ()), INTR, want_color=False)
        uv = np.rint(r.joints_uv[side]).astype(int)
        assert np.all(r.labels[uv[:, 1], uv[:, 0]] == label)
        # The depth there is in front of the joint centre (the surface faces the camera).
        assert np.all(r.depth[uv[:, 1], uv[:, 0]] < r.joints[side][:, 2])


def test_eq6_penalty_is_zero_at_the_rendered_pose_and_grows_away_from_it(two_hands):
    scene, r = two_hands
    hand = scene.hands[0]
    th = np.asarray(hand.theta)
    cloud = INTR.backproject(r.depth)[r.labels == hand.label]
    at_truth = sdf_penalty(cloud, th, hand.shape, hand.side)
    assert at_truth < 2e-5
    moved = th.copy()
    moved[0] += 0.01  # 1 cm sideways
    bent = th.copy()
    bent[6:26:4] = np.clip(bent[6:26:4] + 0.3, 0, 1)  # every base joint flexed further
    assert sdf_penalty(cloud, moved, hand.shape, hand.side) > 0.002
    assert sdf_penalty(cloud, bent, hand.shape, hand.side) > 0.002
    # The other side's model fits worse than the right one.
    other = "right" if hand.side == "left" else "left"
    assert sdf_penalty(cloud, th, hand.shape, other) > 10 * at_truth
