"""Crop/normalise round trip, augmentation consistency, heatmaps, dataset items, loss, metrics."""

from __future__ import annotations

import numpy as np
import pytest

from hpe_train.pose.augment import AugmentConfig, Augmentation, sample_augmentation
from hpe_train.pose.heatmaps import heatmap_argmax, make_heatmaps
from hpe_train.pose.msra import MSRA_INTRINSICS as K
from hpe_train.pose.preprocess import CropInfo, center_of_mass, crop_affine, crop_depth, cube_bbox


@pytest.fixture(scope="module")
def frame(hand_frame):
    d, j = hand_frame
    return d, j, center_of_mass(d, K)


def test_center_of_mass_is_on_the_hand(frame):
    d, j, com = frame
    assert com.shape == (3,) and np.isfinite(com).all()
    z = d[d > 0]
    assert abs(com[2] - z.mean()) < 1.0  # mm: every pixel is inside the band here
    uv = K.project(com[None])[0]
    vs, us = np.nonzero(d > 0)
    assert abs(uv[0] - us.mean()) < 2 and abs(uv[1] - vs.mean()) < 2  # pixels at 320x240
    assert center_of_mass(np.zeros_like(d), K) is None


def test_crop_geometry(frame):
    d, j, com = frame
    img, info = crop_depth(d, com, K)
    assert img.shape == (96, 96) and img.dtype == np.float32 and np.isfinite(img).all()
    assert img.min() >= -1 and img.max() == 1.0
    # The cube's bounding box fills the crop along its longer edge.
    u0, v0, u1, v1 = cube_bbox(com, 175.0, K)
    corners = np.array([[u0, v0], [u1, v1]]) @ info.affine[:, :2].T + info.affine[:, 2]
    ext = corners[1] - corners[0]
    assert max(ext) == pytest.approx(96.0) and min(ext) <= 96.0
    # Hand pixels are normalised around the CoM depth: (d - z_com) / 87.5 mm.
    src = (info.crop_px(j)).round().astype(int)
    on = [(u, v) for u, v in src if 0 <= u < 96 and 0 <= v < 96 and img[v, u] < 1]
    assert len(on) >= 15
    u, v = on[0]
    full = np.linalg.inv(np.vstack([info.affine, [0, 0, 1]])) @ [u, v, 1]
    assert img[v, u] == pytest.approx((d[int(round(full[1])), int(round(full[0]))] - com[2]) / 87.5, abs=1e-5)


@pytest.mark.parametrize("aug", [Augmentation(), Augmentation("offset", (25.0, -30.0, 12.0)),
                                 Augmentation("scale", scale=0.95), Augmentation("rotation", angle_deg=-133.0)])
def test_normalise_round_trip_within_1e4_mm(frame, aug):
    d, j, com = frame
    _, info = crop_depth(d, com + np.asarray(aug.offset_mm), K, 175.0 * aug.scale, aug.angle_deg)
    n = info.to_normalised(j)
    assert n.dtype == np.float32 and np.abs(n).max() < 1.2
    back = info.to_mm(n.astype(np.float64))
    # The stored target is float32 (relative precision 6e-8 of ~1): well under 1e-4 of the
    # cube half-edge, i.e. < 0.01 mm.
    assert np.abs(back - j).max() < 0.01


def test_round_trip_float64_exact(frame):
    d, j, com = frame
    jj = np.asarray(j, np.float64)
    _, rot = crop_depth(d, com, K, 175.0, 77.0)
    assert np.abs(rot.to_mm(np.zeros((1, 3))) - com).max() < 1e-4  # the CoM maps onto itself
    # Without the float32 cast of the targets, mm -> normalised -> mm is exact to 1e-4 mm.
    n = (jj - com) / 87.5
    plain = CropInfo(com, 175.0, crop_affine(com, 175.0, K), 0.0, K)
    assert np.abs(plain.to_mm(n) - jj).max() < 1e-4


def _target_pixels(info: CropInfo, n: np.ndarray) -> np.ndarray:
    """Crop pixel of each normalised target, computed WITHOUT the rotation code of to_normalised:
    the target lives in the augmented camera frame, which the unrotated affine maps to the crop."""
    p = n.astype(np.float64) * (info.cube_mm / 2) + info.com_mm
    m0 = crop_affine(info.com_mm, info.cube_mm, info.intr, 0.0)
    return K.project(p) @ m0[:, :2].T + m0[:, 2]


@pytest.mark.parametrize("seed", range(8))
def test_augmented_depth_and_joints_agree(frame, seed):
    """For every augmentation kind, the crop's depth at each target joint's pixel is the joint's
    normalised depth minus the 6 mm the fake surface lies in front of it."""
    d, j, com = frame
    rng = np.random.default_rng(seed)
    a = sample_augmentation(rng, AugmentConfig(kinds=("none", "offset", "scale", "rotation")[seed % 4:][:1]))
    img, info = crop_depth(d, com + np.asarray(a.offset_mm), K, 175.0 * a.scale, a.angle_deg)
    n = info.to_normalised(j)
    q = np.rint(_target_pixels(info, n)).astype(int)
    ok = (q >= 0).all(1) & (q < 96).all(1)
    got = img[q[ok, 1], q[ok, 0]]
    want = n[ok, 2] - 6.0 / (info.cube_mm / 2)
    close = np.abs(got - want) < 12.0 / (info.cube_mm / 2)  # within 12 mm (overlapping discs)
    assert ok.sum() >= 18 and close.mean() > 0.85, (a, got, want)


def test_rotating_90_degrees_moves_image_and_joints(frame):
    d, j, com = frame
    img0, i0 = crop_depth(d, com, K)
    img90, i90 = crop_depth(d, com, K, angle_deg=90.0)
    # Counter-clockwise by 90 deg about the crop centre is numpy's rot90 exactly (pixel permutation).
    assert (img90 == np.rot90(img0)).mean() > 0.99
    q0, q90 = i0.crop_px(j), i90.crop_px(j)
    np.testing.assert_allclose(q90, np.stack([q0[:, 1], 95 - q0[:, 0]], 1), atol=1e-6)
    # Heatmap peaks follow their joints (24x24 grid: the same quarter turn).
    h0, h90 = make_heatmaps(q0), make_heatmaps(q90)
    p0, p90 = heatmap_argmax(h0), heatmap_argmax(h90)
    inside = (p0 > 0).all(1) & (p0 < 23).all(1)
    np.testing.assert_array_equal(p90[inside], np.stack([p0[inside, 1], 23 - p0[inside, 0]], 1))
    # The normalised target turns too: x' = y, y' = -x (up to perspective), z unchanged.
    n0, n90 = i0.to_normalised(j), i90.to_normalised(j)
    np.testing.assert_allclose(n90[:, 2], n0[:, 2], atol=1e-6)
    assert np.corrcoef(n90[:, 0], n0[:, 1])[0, 1] > 0.99 and np.corrcoef(n90[:, 1], -n0[:, 0])[0, 1] > 0.99


def test_heatmap_peak_location_and_blur():
    q = np.array([[40.2, 10.7], [-30.0, 5.0], [95.0, 95.0]])
    h = make_heatmaps(q)
    assert h.shape == (3, 24, 24) and h.dtype == np.float32
    # (40.2 + 0.5) / 4 - 0.5 = 9.675 -> column 10; (10.7 + 0.5) / 4 - 0.5 = 2.3 -> row 2.
    assert np.unravel_index(h[0].argmax(), (24, 24)) == (2, 10)
    assert h[0, 2, 10] == pytest.approx(0.25) and h[0, 2, 11] == pytest.approx(0.125)
    assert h[0, 1, 11] == pytest.approx(0.0625) and h[0].sum() == pytest.approx(1.0)
    assert h[1].max() == 0.0  # outside the crop: no peak
    assert h[2, 23, 23] == pytest.approx(0.25)


def test_torch_heatmaps_equal_numpy():
    import torch

    from hpe_train.pose.heatmaps import make_heatmaps_torch

    rng = np.random.default_rng(0)
    q = rng.uniform(-10, 105, (4, 21, 2))
    q[0, 0] = [0.0, 0.0]
    q[0, 1] = [95.4, 95.4]
    q[0, 2] = [5.5, 9.5]  # exactly between two heatmap pixels: both round half to even
    t = make_heatmaps_torch(torch.from_numpy(q).float()).numpy()
    for b in range(4):
        np.testing.assert_allclose(t[b], make_heatmaps(q[b].astype(np.float32)), atol=1e-7)


def test_augmentation_ranges():
    rng = np.random.default_rng(0)
    draws = [sample_augmentation(rng) for _ in range(2000)]
    kinds = {k: [a for a in draws if a.kind == k] for k in ("none", "offset", "scale", "rotation")}
    assert all(len(v) > 400 for v in kinds.values())  # uniform over the four
    off = np.array([a.offset_mm for a in kinds["offset"]])
    assert off.min() >= -30 and off.max() <= 30 and off.max() > 29
    sc = np.array([a.scale for a in kinds["scale"]])
    assert sc.min() >= 0.95 and sc.max() <= 1.05
    an = np.array([a.angle_deg for a in kinds["rotation"]])
    assert an.min() >= -180 and an.max() <= 180 and an.max() > 170
    # exactly one kind: the others stay at identity
    assert all(a.scale == 1 and a.angle_deg == 0 for a in kinds["offset"])


def test_dataset_items(pose_data):
    from hpe_train.pose.dataset import PoseCropDataset
    from hpe_train.pose.shards import open_dataset_dir

    shards = open_dataset_dir(pose_data)
    ds = PoseCropDataset(list(shards.values()), augment=True, seed=5)
    assert len(ds) == 72
    for i in (0, 30, 71):
        it = ds[i]
        assert it["depth"].shape == (1, 96, 96) and it["depth"].dtype == np.float32
        assert it["joints"].shape == (21, 3) and it["crop_px"].shape == (21, 2) and "heatmaps" not in it
        assert all(np.isfinite(np.asarray(v, float)).all() for v in it.values())
        assert -1 <= it["depth"].min() and it["depth"].max() <= 1
        assert np.abs(it["joints"]).max() < 1.5
    with_hm = PoseCropDataset(list(shards.values()), augment=True, seed=5, with_heatmaps=True)[30]
    assert with_hm["heatmaps"].shape == (21, 24, 24)
    np.testing.assert_array_equal(with_hm["heatmaps"], make_heatmaps(ds[30]["crop_px"]))
    a, b = ds[7], ds[7]
    np.testing.assert_array_equal(a["depth"], b["depth"])  # augmentation is a function of (seed, epoch, index)
    ds.set_epoch(1)
    assert not np.array_equal(ds[7]["joints"], a["joints"]) or not np.array_equal(ds[7]["depth"], a["depth"])


def test_loss_hand_computed():
    import torch

    from hpe_train.pose.loss import pose_loss

    palm = [0, 1, 5, 9, 13, 17]
    finger = [i for i in range(21) if i not in palm]
    tj = torch.zeros(2, 21, 3)
    tj[:, palm] = 1.0
    th = torch.zeros(2, 21, 24, 24)
    th[:, palm] = 2.0
    pj = torch.zeros(2, 21, 3)
    ph = torch.zeros(2, 21, 24, 24)
    out = {"joints": pj, "palm_joints": pj[:, palm], "finger_joints": pj[:, finger], "heatmaps": ph,
           "palm_heatmaps": ph[:, palm], "finger_heatmaps": ph[:, finger]}
    total, parts = pose_loss(out, tj, th)
    # joints: hand 6/21 of the elements off by 1; palm all off by 1; fingers exact.
    # heatmaps: hand 6/21 of the maps off by 2 (squared 4); palm all off by 2; fingers exact.
    expected = 0.01 * (4 * 6 / 21 + 4 + 0) + (6 / 21 + 1 + 0)
    assert float(total) == pytest.approx(expected, rel=1e-6)
    assert parts["j_palm"] == pytest.approx(1.0) and parts["hm_finger"] == 0.0


def test_metrics():
    from hpe_train.pose.evaluate import PoseMetrics

    gt = np.zeros((2, 21, 3))
    pred = gt.copy()
    pred[0, :, 0] = 3.0  # every joint 3 mm off
    pred[1, 4] = [0, 30.0, 40.0]  # one joint 50 mm off
    m = PoseMetrics()
    m.update(pred[:1], gt[:1])
    m.update(pred[1:], gt[1:])
    c = m.compute()
    assert c["mean_error_mm"] == pytest.approx((21 * 3 + 50) / 42)
    assert c["per_joint_mm"][4] == pytest.approx((3 + 50) / 2) and c["per_joint_mm"][0] == pytest.approx(1.5)
    w = dict(zip(c["thresholds_mm"], c["frames_within"], strict=True))
    assert w[2.0] == 0 and w[3.0] == 0.5 and w[49.0] == 0.5 and w[50.0] == 1.0
    assert "2.69 mm over 2 frames" in str(m)
