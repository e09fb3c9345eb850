"""What the shipped models' data adds: flying pixels, a random sensor per recording, shards
rendered with ground truth, wide-view pose data (the defaults unchanged)."""

from __future__ import annotations

import json

import numpy as np

from glovelabel.synth.sensor import SensorModel, apply_depth_effects, flying_pixels
from hpe_train.seg.synthdata import random_sensor, render_shards


def _step(w=64, h=48):
    d = np.full((h, w), 1.2, np.float32)
    d[:, : w // 2] = 0.5  # a near surface left, a far one right
    return d


def test_flying_pixels_mix_near_and_far_only_at_edges():
    d = _step()
    out = flying_pixels(d, SensorModel(flying_pixel_p=1.0), np.random.default_rng(0))
    changed = out != d
    cols = np.nonzero(changed.any(axis=0))[0]
    assert set(cols) <= {31, 32} and changed.sum() > 0.9 * 2 * d.shape[0]
    assert ((out[changed] > 0.5) & (out[changed] < 1.2)).all()
    # The default model has none, and the same rng gives the same frame as before.
    a = apply_depth_effects(d, SensorModel(focal_baseline_px_m=26.0), np.random.default_rng(1))
    b = apply_depth_effects(d, SensorModel(focal_baseline_px_m=26.0, flying_pixel_p=0.0), np.random.default_rng(1))
    np.testing.assert_array_equal(np.nan_to_num(a), np.nan_to_num(b))


def test_random_sensor_covers_both_kinds():
    ms = [random_sensor(np.random.default_rng(s), SensorModel()) for s in range(40)]
    assert {m.shadow for m in ms} == {True, False}
    assert all(m.flying_pixel_p > 0.25 for m in ms if not m.shadow)
    assert len({m.speckle_holes for m in ms}) > 5


def test_render_shards_ground_truth_and_resume(tmp_path):
    from glovelabel.shards import Status, open_shard

    out = render_shards(tmp_path, 2, 2, seed=5, size=(80, 64), progress=False)
    assert [p.name for p in out] == ["synth-mix-00.h5", "synth-mix-01.h5"]
    s = open_shard(out[1])
    assert (s.width, s.height, s.n_frames) == (80, 64, 2) and s.meta.params["scene"] == "hard"
    assert set(np.unique(s.labels(0))) <= {0, 1, 2} and int(s.status[0]) == int(Status.ACCEPTED)
    assert render_shards(tmp_path, 2, 2, seed=5, size=(80, 64), progress=False) == []  # nothing left to do


def test_wide_views_change_only_when_asked(tmp_path):
    from hpe_train.synth_msra import write_msra_dataset

    a = write_msra_dataset(tmp_path / "a", 1, 1, 2, seed=3, progress=False)
    b = write_msra_dataset(tmp_path / "b", 1, 1, 2, seed=3, progress=False, views="wide")
    assert a["views"] == "msra" and b["views"] == "wide"
    assert json.loads((tmp_path / "b" / "synth_msra.json").read_text())["views"] == "wide"
    ja = (tmp_path / "a" / "P0" / "1" / "joint.txt").read_text()
    jb = (tmp_path / "b" / "P0" / "1" / "joint.txt").read_text()
    assert ja != jb


def test_hand_sides_counts_the_majority_side():
    from hpe_train.infer.chirality import hand_sides

    gt = np.zeros((20, 40), np.uint8)
    gt[:, :15], gt[:, 25:] = 1, 2
    pred = gt.copy()
    pred[:, :10] = 2  # most of the left hand called right
    pred[:, 25:] = 0  # the right hand missed
    assert hand_sides(pred, gt, 50) == [(1, 2), (2, 0)]
    assert hand_sides(gt, gt, 50) == [(1, 1), (2, 2)]
    assert hand_sides(gt, gt, 1000) == []


def test_sensor_like_depth_keeps_the_hand_and_looks_like_a_sensor():
    from hpe_train.synth_msra import MSRA_GESTURES, _gesture_thetas, render_msra_frame, sensor_like
    from glovelabel.synth.hand import HandShape

    rng = np.random.default_rng(4)
    shape = HandShape.sample(np.random.default_rng(1))
    clean, _ = render_msra_frame(_gesture_thetas(rng, MSRA_GESTURES[4], 1, shape)[0], shape, rng, noise_mm=0.0)
    outs = [sensor_like(clean, np.random.default_rng(s)) for s in range(6)]
    hand = clean > 0
    for d in outs:
        assert d.dtype == np.float32 and not np.isnan(d).any()
        assert not (d[~hand] > 0).any()                      # nothing appears off the hand
        kept = (d > 0) & hand
        assert 0.85 * hand.sum() < kept.sum() <= hand.sum()  # a few pixels lost, the hand remains
        diff = d[kept] - clean[kept]
        assert 0.2 < (diff != 0).mean() and np.median(np.abs(diff)) < 5.0  # noise and steps move many pixels
        assert diff.max() <= 60.0 + 10.0                     # flying pixels stay near the hand
    assert len({int((d > 0).sum()) for d in outs}) > 1    # each draw its own
