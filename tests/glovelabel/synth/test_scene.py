"""Scenes, motion and sensor effects of the synthetic recordings (small 160x120 renders)."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M
from glovelabel.synth.motion import MotionConfig, catmull_rom, two_hand_motion
from glovelabel.synth.scene import DEFAULT_INTRINSICS, PRESETS, SyntheticSequence, rgb_to_hsv
from glovelabel.synth.sensor import (SensorModel, depth_sigma_m, projector_shadow, quantise_depth,
                                     shift_image)

SMALL = DEFAULT_INTRINSICS.scaled(0.25)  # 160x120: 16x fewer rays than the real thing


@pytest.fixture(scope="module")
def easy_frames():
    seq = SyntheticSequence("easy", 3, 40, SMALL)
    return seq, [seq.frame(i) for i in (0, 13, 26, 39)]


@pytest.fixture(scope="module")
def hard_frames():
    seq = SyntheticSequence("hard", 3, 40, SMALL)
    return seq, [seq.frame(i) for i in (0, 13, 26, 39)]


def _same(a, b):
    return np.array_equal(a, b, equal_nan=True)


def test_same_seed_gives_identical_frames(easy_frames):
    _, frames = easy_frames
    again = SyntheticSequence("easy", 3, 40, SMALL).frame(13)
    f = frames[1]
    assert _same(f.color, again.color) and _same(f.depth, again.depth) and _same(f.labels, again.labels)
    for side in ("left", "right"):
        assert _same(f.joints[side], again.joints[side])


def test_other_seed_gives_other_frames(easy_frames):
    _, frames = easy_frames
    other = SyntheticSequence("easy", 4, 40, SMALL).frame(13)
    assert not _same(frames[1].depth, other.depth)
    assert not _same(frames[1].joints["left"], other.joints["left"])


def test_frame_types_and_ranges(easy_frames):
    _, frames = easy_frames
    for f in frames:
        assert f.color.shape == (120, 160, 3) and f.color.dtype == np.uint8
        assert f.depth.shape == (120, 160) and f.depth.dtype == np.float32
        assert f.labels.dtype == np.uint8 and set(np.unique(f.labels)) <= {0, 1, 2}
        d = f.depth[np.isfinite(f.depth)]
        assert d.size > 0.2 * f.depth.size
        assert d.min() >= DEPTH_MIN_M and d.max() <= DEPTH_MAX_M
        for side in ("left", "right"):
            assert f.joints[side].shape == (21, 3) and np.isfinite(f.joints[side]).all()


def test_gt_labels_only_where_depth_valid(easy_frames, hard_frames):
    for _, frames in (easy_frames, hard_frames):
        for f in frames:
            hand = f.labels != 0
            assert np.isfinite(f.depth[hand]).all()
            # The ground truth is the clean render's labels, restricted (never invented).
            assert np.array_equal(f.labels[hand], f.clean_labels[hand])
            dropped = (f.clean_labels != 0) & ~hand
            assert not np.isfinite(f.depth[dropped]).any()
            for side, lab in (("left", 1), ("right", 2)):
                assert f.visible[side] == bool((f.labels == lab).any())


def test_joints_project_onto_their_hand(easy_frames):
    seq, frames = easy_frames
    checked = 0
    for f in frames:
        for side, lab in (("left", 1), ("right", 2)):
            mask = f.clean_labels == lab
            if mask.sum() < 150:
                continue  # mostly out of frame or hidden
            uv = np.rint(seq.intr.project(f.joints[side])).astype(int)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < 160) & (uv[:, 1] >= 0) & (uv[:, 1] < 120)
            near = [mask[max(v - 2, 0):v + 3, max(u - 2, 0):u + 3].any() for u, v in uv[inside]]
            assert np.mean(near) > 0.6, (side, f.index, np.mean(near))
            checked += 1
    assert checked >= 3


def test_easy_and_hard_differ_as_designed(easy_frames, hard_frames):
    e, h = PRESETS["easy"], PRESETS["hard"]
    assert h.n_clutter > e.n_clutter and h.n_nasty > e.n_nasty == 0
    assert h.hue_drift_deg > e.hue_drift_deg and h.light_intensity_drift > e.light_intensity_drift
    assert h.motion.overlap_p > e.motion.overlap_p and h.sensor.speckle_holes > e.sensor.speckle_holes
    es, ef = easy_frames
    hs, hf = hard_frames
    assert hs.layout.clutter_kinds.count("nasty") == 2 and es.layout.clutter_kinds.count("nasty") == 0
    # Measured effects: hard loses more hand pixels to holes and its light changes more.
    lost = [np.mean([(f.clean_labels != 0).sum() - (f.labels != 0).sum() for f in fr]) /
            np.mean([max((f.clean_labels != 0).sum(), 1) for f in fr]) for fr in (ef, hf)]
    assert lost[1] > lost[0]
    assert np.ptp(hs.light_gain) > np.ptp(es.light_gain)
    # The colour camera is misregistered more in hard (scaled with the resolution).
    assert hs.sensor.misregistration_px[0] > es.sensor.misregistration_px[0] > 0


def test_glove_hue_drifts_a_few_degrees():
    for name, max_deg in (("easy", 8.0), ("hard", 25.0)):
        seq = SyntheticSequence(name, 11, 300, SMALL)
        h = np.array([seq.glove_hsv(i)["left"][0] for i in range(300)]) * 2.0  # H units -> degrees
        drift = np.ptp(h)
        assert 0.2 < drift < max_deg, (name, drift)
        assert np.abs(np.diff(h)).max() < 1.0  # smooth: under a degree per frame


def test_clutter_close_in_hue_differs_in_saturation_or_value():
    for name in ("easy", "hard"):
        seq = SyntheticSequence(name, 5, 2, SMALL)
        lay, p = seq.layout, seq.preset
        clutter = lay.static[len(lay.static) - len(lay.clutter_kinds):]
        gloves = [p.glove_left_hsv, p.glove_right_hsv]
        n_close = 0
        for prim, kind in zip(clutter, lay.clutter_kinds, strict=True):
            if kind == "random":
                continue
            hsv = rgb_to_hsv(prim.color)
            g = min(gloves, key=lambda c: min(abs(c[0] - hsv[0]), 180 - abs(c[0] - hsv[0])))
            dh = min(abs(g[0] - hsv[0]), 180 - abs(g[0] - hsv[0]))
            if kind == "close_hue":
                assert dh <= 8.5 and (hsv[1] < 0.4 * g[1] or hsv[2] < 0.35 * g[2])
                n_close += 1
            else:  # nasty: nearly the glove's hue, only moderately different S / V, inside R_D
                assert dh <= 3.5 and 0.6 * g[1] < hsv[1] < 0.9 * g[1]
                z = prim.center[2] if hasattr(prim, "center") else prim.a[2]  # capsules have ends a, b
                assert DEPTH_MIN_M < z < DEPTH_MAX_M
        assert n_close == 2 * p.n_close_hue


def test_motion_is_smooth_and_in_the_working_volume():
    cfg = MotionConfig()
    m = two_hand_motion(np.random.default_rng(0), 300, DEFAULT_INTRINSICS, cfg)
    m2 = two_hand_motion(np.random.default_rng(0), 300, DEFAULT_INTRINSICS, cfg)
    for side in ("left", "right"):
        th = m[side]
        assert th.shape == (300, 26) and np.array_equal(th, m2[side])
        assert (th[:, 3:] >= 0).all() and (th[:, 3:] <= 1).all()
        z = th[:, 2]
        assert z.min() > 0.3 and z.max() < 0.95
        step = np.linalg.norm(np.diff(th[:, :3], axis=0), axis=1)
        assert step.max() < 0.03  # metres per frame at 30 fps: < 0.9 m/s
        assert np.abs(np.diff(th[:, 6:], axis=0)).max() < 0.1  # articulation: smooth


def test_hands_sometimes_overlap_and_leave_the_frame():
    cfg = PRESETS["hard"].motion
    m = two_hand_motion(np.random.default_rng(1), 1800, DEFAULT_INTRINSICS, cfg)
    uv = {s: DEFAULT_INTRINSICS.project(m[s][:, :3]) for s in m}
    out = [((uv[s][:, 0] < -40) | (uv[s][:, 0] > 680) | (uv[s][:, 1] > 520)).mean() for s in uv]
    assert 0 < max(out) < 0.3
    close = np.linalg.norm(uv["left"] - uv["right"], axis=1) < 40
    assert 0 < close.mean() < 0.5


def test_catmull_rom_interpolates_keys():
    keys = np.array([[0.0], [1.0], [0.0], [2.0]])
    c = catmull_rom(keys, 7, 2)
    assert np.allclose(c[[0, 2, 4, 6], 0], keys[:, 0])


def test_depth_noise_grows_with_z_squared():
    rng = np.random.default_rng(0)
    model = SensorModel(focal_baseline_px_m=26.0)
    sds = []
    for z in (0.5, 1.0):
        d = quantise_depth(np.full((200, 200), z, np.float32), model, rng)
        sds.append(float(np.std(d - z)))
        assert abs(sds[-1] - depth_sigma_m(z, model)) < 0.5 * depth_sigma_m(z, model)
    assert 2.5 < sds[1] / sds[0] < 6.0  # ideal 4


def test_projector_shadow_has_the_disparity_gap_width():
    d = np.full((10, 100), 1.0, np.float32)
    d[:, 20:40] = 0.5
    fb = 10.0  # gap = fb * (1/0.5 - 1/1.0) = 10 px
    sh = projector_shadow(d, SensorModel(focal_baseline_px_m=fb, max_shadow_px=24))
    cols = np.flatnonzero(sh[5])
    assert cols.min() == 40 and cols.max() == 49


def test_shift_image_moves_colour():
    img = np.zeros((20, 20, 3), np.uint8)
    img[5, 5] = 255
    s = shift_image(img, 2, 1)
    assert s[6, 7, 0] == 255 and s[5, 5, 0] == 0


def test_clutter_is_in_view():
    # A confuser outside the image tests nothing: every clutter object's anchor must project inside.
    for name in ("easy", "hard"):
        for seed in range(6):
            lay = SyntheticSequence(name, seed, 2, DEFAULT_INTRINSICS).layout
            clutter = lay.static[len(lay.static) - len(lay.clutter_kinds):]
            for prim in clutter:
                c = np.asarray(prim.center if hasattr(prim, "center") else prim.a)
                u, v = DEFAULT_INTRINSICS.project(c[None])[0]
                assert 0 <= u < 640 and 0 <= v < 480, (name, seed, prim)
