"""Depth normalisation, resizing, paired augmentation, frame selection and splits."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.errors import InputError, ShardError, TrainingError
from glovelabel.shards import Status
from hpe_train.seg.augment import AugmentParams, Transform, apply_transform, augment_crop, augment_pair, swap_hands
from hpe_train.seg.dataset import (
    SegDataset,
    discover_shards,
    leave_one_out,
    normalize_depth,
    open_shards,
    resize_depth,
    resize_labels,
    select_frames,
    split_by_recording,
)


def test_normalize_depth_eq1():
    d = np.array([0.15, 1.5, 0.825, 0.1, 1.6, np.nan], np.float32)
    np.testing.assert_allclose(normalize_depth(d), [0.0, 1.0, 0.5, -1, -1, -1], atol=1e-6)
    assert normalize_depth(d).dtype == np.float32


def test_resize_nearest_and_nan_aware_area():
    d = np.array([[1.0, 1.0, np.nan, np.nan], [1.0, 3.0, np.nan, 2.0]], np.float32)
    area = resize_depth(d, (2, 1), "area")
    np.testing.assert_allclose(area[0, 0], 1.5)  # mean of the valid values only
    assert np.isnan(area[0, 1])  # 1 of 4 valid: below half -> invalid
    near = resize_depth(d, (2, 1), "nearest")
    assert set(np.unique(near[np.isfinite(near)])) <= {1.0, 2.0, 3.0}  # nearest never invents depths
    lab = np.array([[0, 1, 2, 2], [0, 1, 2, 2]], np.uint8)
    assert resize_labels(lab, (2, 1)).tolist() == [[0, 2]]


def test_flip_swaps_hands_and_mirrors(make_frame):
    rng = np.random.default_rng(0)
    d, lab = make_frame(rng)
    d2, lab2 = apply_transform(d, lab, Transform(0.0, 0.0, 0.0, True))
    np.testing.assert_array_equal(lab2, swap_hands(lab[:, ::-1]))
    np.testing.assert_array_equal(np.isnan(d2), np.isnan(d[:, ::-1]))
    # The left hand was in the left half; after the flip, label 1 (left) is in the left half again
    # because the mirrored right hand became a left hand.
    cols = np.nonzero(lab2 == 1)[1]
    assert cols.mean() < lab.shape[1] / 2


def test_translation_fills_invalid_and_background(make_frame):
    rng = np.random.default_rng(1)
    d, lab = make_frame(rng)
    d2, lab2 = apply_transform(d, lab, Transform(0.0, 10.0, -5.0, False))
    assert np.isnan(d2[:, :10]).all() and (lab2[:, :10] == 0).all()
    assert np.isnan(d2[-5:, :]).all()
    np.testing.assert_array_equal(lab2[:-5, 10:], lab[5:, :-10])
    np.testing.assert_array_equal(d2[:-5, 10:], d[5:, :-10])


def test_random_augmentation_keeps_pairs_consistent(make_frame):
    rng = np.random.default_rng(2)
    d, lab = make_frame(rng)
    for seed in range(20):
        d2, lab2 = augment_pair(d, lab, np.random.default_rng(seed), AugmentParams())
        assert d2.shape == d.shape and lab2.dtype == np.uint8 and set(np.unique(lab2)) <= {0, 1, 2}
        hand = lab2 > 0
        # Hand pixels carry hand depths (~0.5 m) or an original hole: labels and depth moved together.
        assert np.all((np.abs(d2[hand] - 0.5) < 0.05) | np.isnan(d2[hand]))


def test_crop_windows_are_pairs_of_the_transformed_frame_and_usually_hold_a_hand(make_frame):
    rng = np.random.default_rng(3)
    d, lab = make_frame(rng)
    h, w = lab.shape
    with_hand = 0
    for seed in range(40):
        d2, lab2 = augment_crop(d, lab, np.random.default_rng(seed), AugmentParams(), (w // 2, h // 2), 0.7)
        assert d2.shape == lab2.shape == (h // 2, w // 2) and lab2.dtype == np.uint8
        hand = lab2 > 0
        assert np.all((np.abs(d2[hand] - 0.5) < 0.05) | np.isnan(d2[hand]))
        with_hand += bool(hand.any())
    assert with_hand >= 24  # ~70 % are placed around a hand pixel, the rest anywhere
    # without augmentation a window is an exact sub-array of the frame
    d3, lab3 = augment_crop(d, lab, np.random.default_rng(0), None, (w // 2, h // 2), 1.0)
    found = [(y0, x0) for y0 in range(h - h // 2 + 1) for x0 in range(w - w // 2 + 1)
             if np.array_equal(lab[y0:y0 + h // 2, x0:x0 + w // 2], lab3)
             and np.array_equal(d[y0:y0 + h // 2, x0:x0 + w // 2], d3, equal_nan=True)]
    assert found and lab3.any()
    with pytest.raises(ValueError, match="larger than"):
        augment_crop(d, lab, rng, None, (w + 16, h))


def test_dataset_items_and_epoch_determinism(blob_shards):
    shards = open_shards(blob_shards)
    refs = select_frames(shards)
    assert len(refs) == 24
    ds = SegDataset(shards, refs, size=(32, 32), augment=AugmentParams(), seed=3)
    x, y = ds[5]
    assert x.shape == (1, 32, 32) and y.shape == (32, 32)
    assert x.dtype.is_floating_point and not x.isnan().any() and x.min() >= -1 and x.max() <= 1
    assert set(y.unique().tolist()) <= {0, 1, 2}
    x2, _ = ds[5]
    assert (x == x2).all()  # same (seed, epoch, index) -> same sample
    ds.set_epoch(1)
    assert not (ds[5][0] == x).all()  # a new epoch draws a new transform
    cropped = SegDataset(shards, refs, size=(32, 32), augment=AugmentParams(), seed=3, crop=(16, 16))
    xc, yc = cropped[5]
    assert xc.shape == (1, 16, 16) and yc.shape == (16, 16) and (cropped[5][0] == xc).all()


def test_select_frames_statuses(tmp_path, make_shard):
    p = make_shard(tmp_path / "r.h5", "r", 4, 0,
                         status=[Status.ACCEPTED, Status.EDITED, Status.UNREVIEWED, Status.REJECTED])
    shards = open_shards([p])
    assert [r.frame for r in select_frames(shards)] == [0, 1]
    assert [r.frame for r in select_frames(shards, include_unreviewed=True)] == [0, 1, 2]


def test_no_accepted_frames_says_include_unreviewed(tmp_path, make_shard):
    p = make_shard(tmp_path / "r.h5", "r", 3, 0, status=Status.UNREVIEWED)
    with pytest.raises(TrainingError, match="--include-unreviewed"):
        select_frames(open_shards([p]))


def test_split_by_recording_never_mixes(blob_shards, tmp_path, make_shard):
    extra = make_shard(tmp_path / "shards" / "rec-a-part2.h5", "rec-a", 3, 9)
    shards = open_shards(blob_shards + [extra])
    s = split_by_recording(shards, val_fraction=0.34, seed=0)
    train_recs = {shards[i].meta.recording_id for i in s.train}
    val_recs = {shards[i].meta.recording_id for i in s.val}
    assert train_recs and val_recs and not train_recs & val_recs and len(val_recs) == 1
    s2 = split_by_recording(shards, val_recordings=["rec-a"])
    assert {shards[i].meta.recording_id for i in s2.val} == {"rec-a"} and len(s2.val) == 2
    with pytest.raises(TrainingError, match="rec-zz not found"):
        split_by_recording(shards, val_recordings=["rec-zz"])
    folds = leave_one_out(shards, "recording")
    assert [g for g, _ in folds] == ["rec-a", "rec-b", "rec-c"]
    assert all(not set(f.train) & set(f.val) for _, f in folds)


def test_bad_inputs(tmp_path, blob_shards, make_shard):
    with pytest.raises(InputError, match="no such shard"):
        discover_shards([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no \\*.h5 shards"):
        discover_shards([tmp_path / "empty"])
    (tmp_path / "junk.h5").write_bytes(b"definitely not hdf5")
    with pytest.raises(ShardError, match="junk.h5"):
        open_shards([tmp_path / "junk.h5"])
    big = make_shard(tmp_path / "big.h5", "big", 2, 0, h=64, w=80)
    with pytest.raises(TrainingError, match="different resolutions"):
        open_shards(blob_shards + [big])


def test_cache_gives_identical_items(blob_shards):
    shards = open_shards(blob_shards)
    refs = select_frames(shards)
    plain = SegDataset(shards, refs, size=(32, 24), augment=AugmentParams(), seed=1)
    cached = SegDataset(shards, refs, size=(32, 24), augment=AugmentParams(), seed=1, cache=True)
    for epoch in (0, 1):
        plain.set_epoch(epoch)
        cached.set_epoch(epoch)
        for k in (0, 7, 23):
            a, b = plain[k], cached[k]
            assert (a[0] == b[0]).all() and (a[1] == b[1]).all()
    assert len(cached._cache) == 3
    # The uint16 fast path equals resizing the float depth in metres.
    d, _ = plain.raw(4)
    r = refs[4]
    np.testing.assert_array_equal(d, resize_depth(shards[r.shard].depth(r.frame), (32, 24)))
