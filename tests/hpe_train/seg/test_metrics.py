"""Global confusion matrix, precision / recall / F1, largest-component post-processing."""

from __future__ import annotations

import numpy as np
import torch

from hpe_train.seg.metrics import SegConfusion, component_vote, keep_largest_components, scores_from_confusion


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


def _probs(labels: np.ndarray, confidence: np.ndarray | float = 0.8) -> np.ndarray:
    """Softmax-like (3, H, W) probabilities whose argmax is ``labels``."""
    conf = np.broadcast_to(confidence, labels.shape)
    p = np.full((3, *labels.shape), 0.0)
    for c in range(3):
        p[c] = np.where(labels == c, conf, (1 - conf) / 2)
    return p


def test_component_vote_makes_a_mixed_hand_one_label():
    lab = np.zeros((20, 30), np.uint8)
    lab[4:14, 3:11] = 1      # one hand, 80 px: mostly left ...
    lab[4:14, 10:11] = 2     # ... with a 10 px right strip (< split fraction)
    out = component_vote(_probs(lab))
    assert (out[4:14, 3:11] == 1).all() and (out == 2).sum() == 0 and (out[lab == 0] == 0).all()
    # keep_largest_components (thesis) keeps the wrong strip as the "right hand" instead.
    assert (keep_largest_components(lab) == 2).sum() == 10


def test_component_vote_weighs_probabilities_not_pixel_counts():
    lab = np.zeros((10, 10), np.uint8)
    lab[2:8, 2:6] = 1   # 24 px left at 0.4
    lab[2:8, 6:8] = 2   # 12 px right at 0.95: summed right prob 12*.95 + 24*.3 = 18.6 > left 24*.4 + 12*.025
    conf = np.where(lab == 2, 0.95, 0.4)
    out = component_vote(_probs(lab, conf), split_fraction=0.5)
    assert (out[lab > 0] == 2).all()


def test_component_vote_keeps_separate_and_touching_hands():
    lab = np.zeros((20, 40), np.uint8)
    lab[3:12, 2:10] = 1
    lab[3:12, 25:33] = 2
    lab[15:17, 15:17] = 1    # stray 4 px blob: not the largest left component
    out = component_vote(_probs(lab))
    assert (out[3:12, 2:10] == 1).all() and (out[3:12, 25:33] == 2).all() and (out[15:17, 15:17] == 0).all()
    # Two hands touching in one component, each about half: per-pixel labels are kept.
    touch = np.zeros((20, 40), np.uint8)
    touch[3:12, 2:12] = 1
    touch[3:12, 12:22] = 2
    out = component_vote(_probs(touch), split_fraction=0.25)
    assert (out == touch).all()
    assert (component_vote(_probs(touch), split_fraction=1.0) > 0).sum() == (touch > 0).sum()
    assert component_vote(_probs(np.zeros((5, 5), np.uint8))).sum() == 0


def test_flip_tta_is_mirror_equivariant():
    from hpe_train.models.registry import create_model
    from hpe_train.seg.evaluate import predict_probs

    torch.manual_seed(0)
    model = create_model("handseg-8").eval()
    x = torch.rand(2, 1, 32, 48) * 2 - 1
    with torch.inference_mode():
        p = predict_probs(model, x, tta_flip=True)
        q = predict_probs(model, x.flip(-1), tta_flip=True)
        plain = predict_probs(model, x)
    assert p.shape == (2, 3, 32, 48) and torch.isfinite(p).all()
    assert torch.allclose(p.sum(1), torch.ones(2, 32, 48), atol=1e-5)
    # The mirrored frame's prediction is the mirrored prediction with the hands swapped.
    assert torch.allclose(q, p.flip(-1)[:, [0, 2, 1]], atol=1e-5)
    assert not torch.allclose(plain, p, atol=1e-4)  # an untrained net is not mirror-symmetric
