"""Global confusion matrix, precision / recall / F1, largest-component post-processing."""

from __future__ import annotations

import numpy as np
import torch

from hpe_train.seg.metrics import SegConfusion, keep_largest_components, scores_from_confusion


def test_global_matrix_is_not_mean_of_per_frame_scores():
    conf = SegConfusion()
    # Frame 1: 4 left pixels, all found. Frame 2: 1 left pixel, missed, plus one false left.
    conf.update(torch.tensor([1, 1, 1, 1, 0, 0]), torch.tensor([1, 1, 1, 1, 0, 0]))
    conf.update(np.array([0, 1, 0]), np.array([1, 0, 0]))
    s = conf.compute()
    left = s.by_name("left")
    assert (left.precision, left.recall) == (4 / 5, 4 / 5)  # per-frame mean recall would be 0.5
    assert abs(left.f1 - 0.8) < 1e-12 and left.support == 5 and s.pixels == 9
    assert s.confusion[1] == (1, 4, 0)
    assert s.by_name("right").f1 == 0.0 and s.by_name("right").support == 0  # zero-division -> 0
    assert abs(s.hand_f1 - 0.4) < 1e-12
    assert "macro hand F1 0.4000" in str(conf)


def test_scores_from_known_matrix():
    cm = np.array([[90, 5, 5], [2, 8, 0], [1, 1, 8]])
    s = scores_from_confusion(cm)
    r = s.by_name("right")
    assert abs(r.precision - 8 / 13) < 1e-12 and abs(r.recall - 8 / 10) < 1e-12
    assert abs(r.f1 - 2 * (8 / 13) * 0.8 / (8 / 13 + 0.8)) < 1e-12
    assert abs(s.pixel_accuracy - 106 / 120) < 1e-12
    assert scores_from_confusion(np.array(s.to_dict()["confusion"])) == s


def test_keep_largest_component_per_hand():
    lab = np.zeros((10, 12), np.uint8)
    lab[1:5, 1:5] = 1  # big left
    lab[8, 8] = 1  # stray left island
    lab[6:9, 1:4] = 2  # big right
    lab[0, 11] = 2  # stray right island
    out = keep_largest_components(lab)
    assert (out == 1).sum() == 16 and (out == 2).sum() == 9
    assert out[8, 8] == 0 and out[0, 11] == 0
    assert keep_largest_components(np.zeros((4, 4), np.uint8)).max() == 0
