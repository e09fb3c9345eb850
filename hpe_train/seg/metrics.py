"""Segmentation metrics of thesis §3.4 and the largest-component post-processing.

Per-pixel confusion matrices of all test frames are summed into ONE global matrix; precision,
recall and F1 per class (background, left, right) come from it, and the macro hand F1 is the
mean of the left and right F1. A class with no predicted (or no true) pixels gets precision
(or recall) 0, the usual zero-division convention, and its support tells the reader why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

CLASS_NAMES = ("background", "left", "right")
HAND_CLASSES = (1, 2)


@dataclass(frozen=True)
class ClassScores:
    """Precision, recall, F1 in [0, 1] and support (ground-truth pixels) of one class."""

    name: str
    precision: float
    recall: float
    f1: float
    support: int
    predicted: int


@dataclass(frozen=True)
class SegScores:
    """Scores computed from one global confusion matrix (rows = truth, columns = prediction)."""

    classes: tuple[ClassScores, ...]
    hand_f1: float  # macro mean of the left and right F1
    pixel_accuracy: float
    pixels: int
    confusion: tuple[tuple[int, ...], ...]

    def by_name(self, name: str) -> ClassScores:
        return next(c for c in self.classes if c.name == name)

    def to_dict(self) -> dict:
        return {"classes": {c.name: {"precision": c.precision, "recall": c.recall, "f1": c.f1,
                                     "support": c.support, "predicted": c.predicted} for c in self.classes},
                "hand_f1": self.hand_f1, "pixel_accuracy": self.pixel_accuracy, "pixels": self.pixels,
                "confusion": [list(r) for r in self.confusion]}

    @classmethod
    def from_dict(cls, d: dict) -> "SegScores":
        return scores_from_confusion(np.asarray(d["confusion"], dtype=np.int64))

    def flat(self, prefix: str = "") -> dict[str, float]:
        """{"left_f1": ..., "hand_f1": ...} for metric logs."""
        out = {f"{prefix}{c.name}_{k}": getattr(c, k) for c in self.classes for k in ("precision", "recall", "f1")}
        out[f"{prefix}hand_f1"] = self.hand_f1
        out[f"{prefix}pixel_accuracy"] = self.pixel_accuracy
        out[f"{prefix}pixels"] = self.pixels
        return out

    def __str__(self) -> str:
        lines = [f"{'class':<12}{'precision':>10}{'recall':>10}{'F1':>10}{'support':>12}"]
        for c in self.classes:
            lines.append(f"{c.name:<12}{c.precision:>10.4f}{c.recall:>10.4f}{c.f1:>10.4f}{c.support:>12,}")
        lines.append(f"macro hand F1 {self.hand_f1:.4f}   pixel accuracy {self.pixel_accuracy:.4f}   "
                     f"pixels {self.pixels:,}")
        return "\n".join(lines)


def _safe_div(a: float, b: float) -> float:
    return float(a) / float(b) if b else 0.0


def scores_from_confusion(cm: np.ndarray) -> SegScores:
    """Per-class scores from a KxK confusion matrix (rows truth, columns prediction)."""
    cm = np.asarray(cm, dtype=np.int64)
    tp = np.diag(cm)
    pred = cm.sum(0)
    true = cm.sum(1)
    classes = []
    for k, name in enumerate(CLASS_NAMES[: len(cm)]):
        p = _safe_div(tp[k], pred[k])
        r = _safe_div(tp[k], true[k])
        classes.append(ClassScores(name, p, r, _safe_div(2 * p * r, p + r), int(true[k]), int(pred[k])))
    hands = [classes[k].f1 for k in HAND_CLASSES if k < len(classes)]
    return SegScores(tuple(classes), float(np.mean(hands)) if hands else 0.0, _safe_div(tp.sum(), cm.sum()),
                     int(cm.sum()), tuple(tuple(int(v) for v in row) for row in cm))


class SegConfusion:
    """Accumulates one global confusion matrix over every pixel of every frame.

    ``update(pred, target)`` takes integer label maps (torch or NumPy, any matching shape);
    ``compute()`` returns :class:`SegScores`; ``matrix`` is the int64 (3, 3) tensor, which a
    distributed evaluator sums over ranks before ``compute``."""

    def __init__(self, num_classes: int = 3):
        self.num_classes = num_classes
        self.matrix = torch.zeros((num_classes, num_classes), dtype=torch.int64)

    def update(self, pred, target) -> None:
        pred = torch.as_tensor(pred).reshape(-1).to("cpu", torch.int64)
        target = torch.as_tensor(target).reshape(-1).to("cpu", torch.int64)
        if pred.shape != target.shape:
            raise ValueError(f"prediction has {pred.numel()} pixels, target {target.numel()}")
        k = self.num_classes
        self.matrix += torch.bincount(target * k + pred, minlength=k * k).reshape(k, k)

    def reset(self) -> None:
        self.matrix.zero_()

    def compute(self) -> SegScores:
        return scores_from_confusion(self.matrix.numpy())

    def __str__(self) -> str:
        return str(self.compute())


def keep_largest_components(labels: np.ndarray, classes: tuple[int, ...] = HAND_CLASSES,
                            median_ksize: int = 0) -> np.ndarray:
    """Post-processing of §3.3: for each hand class keep only its largest 8-connected
    component (other pixels of that class become background). ``median_ksize`` > 1 applies
    a median blur first (the thesis mentions one; off by default). HxW uint8 in, uint8 out."""
    import cv2

    lab = np.ascontiguousarray(labels, dtype=np.uint8)
    if median_ksize and median_ksize > 1:
        lab = cv2.medianBlur(lab, int(median_ksize))
    out = np.zeros_like(lab)
    for c in classes:
        mask = (lab == c).astype(np.uint8)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            continue
        biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        out[comp == biggest] = c
    return out


def component_vote(probs: np.ndarray, split_fraction: float = 0.25) -> np.ndarray:
    """Post-processing beyond the thesis: label whole hands, not pixels.

    ``probs`` is the softmax output (3, H, W) float (background, left, right) at the network's
    resolution. Pixels whose argmax is a hand form the foreground; each 8-connected foreground
    component takes the hand whose summed probability over the component is larger, which removes
    left/right mixing inside one hand. A component whose argmax minority hand still covers at least
    ``split_fraction`` of it is taken as two touching hands and keeps its per-pixel labels. Then,
    per hand, only the largest component is kept (as :func:`keep_largest_components`).
    Returns HxW uint8 labels."""
    import cv2

    pred = np.argmax(probs, axis=0).astype(np.uint8)
    fg = (pred > 0).astype(np.uint8)
    n, comp = cv2.connectedComponents(fg, connectivity=8)
    if n <= 1:
        return np.zeros_like(pred)
    flat = comp.ravel()
    p_left = np.bincount(flat, weights=probs[1].ravel(), minlength=n)
    p_right = np.bincount(flat, weights=probs[2].ravel(), minlength=n)
    n_left = np.bincount(flat, weights=(pred.ravel() == 1), minlength=n)
    n_right = np.bincount(flat, weights=(pred.ravel() == 2), minlength=n)
    minority = np.minimum(n_left, n_right) / np.maximum(n_left + n_right, 1)
    # Per component: 1 or 2 = voted hand, 0 = keep per-pixel labels (touching hands), index 0 = background.
    vote = np.where(p_left >= p_right, 1, 2).astype(np.uint8)
    vote[minority >= split_fraction] = 0
    vote[0] = 0
    voted = vote[comp]
    out = np.where(voted > 0, voted, pred).astype(np.uint8)
    out[fg == 0] = 0
    return keep_largest_components(out)
