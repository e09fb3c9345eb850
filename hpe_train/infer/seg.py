"""Run a trained HandSeg checkpoint on depth frames (for the demo and other pipelines).

    seg = HandSegPredictor("models/handseg-8.pt")
    labels = seg.predict(depth_m)          # HxW uint8 at the input's resolution (component vote)

Depth is resized (nearest) to the checkpoint's network size, normalised by thesis eq. (1) in
its depth range, run in PyTorch or ONNX Runtime (``backend``), and post-processed at the
network size; labels come back at the input's resolution (nearest).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hpe_train.checkpoint import load_model
from hpe_train.infer.backend import Runner
from hpe_train.seg.dataset import normalize_depth, resize_depth
from hpe_train.seg.metrics import component_vote, keep_largest_components

POSTPROCESS = ("vote", "largest", "none")


def softmax(logits: np.ndarray, axis: int = 0) -> np.ndarray:
    """Softmax of float logits along ``axis`` (numerically stable)."""
    e = np.exp(logits - logits.max(axis, keepdims=True))
    return e / e.sum(axis, keepdims=True)


class HandSegPredictor:
    """A seg checkpoint's model in eval mode plus its input conventions (size, depth range).

    ``checkpoint``: any HandSeg checkpoint (a pose checkpoint is refused with one line, a
    corrupt file too: TrainingError). ``backend``: "torch" or "onnx"; ``threads`` > 0 sets
    ONNX Runtime's thread count (PyTorch's is the process's ``torch.set_num_threads``)."""

    def __init__(self, checkpoint: str | Path, device: str = "cpu", backend: str = "torch", threads: int = 0):
        self.model, payload = load_model(checkpoint, "seg", device)
        cfg = payload["config"]
        self.size = tuple(cfg["size"])  # (width, height) pixels the network runs at
        self.depth_range_m = tuple(cfg["depth_range_m"])
        self.name = cfg["model"]
        self.path = Path(checkpoint)
        w, h = self.size
        self.runner = Runner(self.model, np.zeros((1, 1, h, w), np.float32), backend, threads)

    def network_input(self, depth_m: np.ndarray) -> np.ndarray:
        """(h, w) float32 normalised network input for HxW depth in metres (NaN invalid)."""
        return normalize_depth(resize_depth(np.asarray(depth_m, np.float32), self.size), *self.depth_range_m)

    def logits(self, depth_m: np.ndarray) -> np.ndarray:
        """(3, h, w) float32 logits at the network size for HxW depth in metres (NaN invalid)."""
        return self.runner(self.network_input(depth_m)[None, None])["out"][0]

    def postprocess(self, logits: np.ndarray, mode: str | bool = "vote") -> np.ndarray:
        """(h, w) uint8 labels at the network size from (3, h, w) logits (see :meth:`predict`)."""
        mode = {True: "largest", False: "none"}.get(mode, mode)
        if mode not in POSTPROCESS:
            raise ValueError(f"postprocess must be one of {', '.join(POSTPROCESS)}, got {mode!r}")
        if mode == "vote":
            return component_vote(softmax(logits))
        lab = logits.argmax(0).astype(np.uint8)
        return keep_largest_components(lab) if mode == "largest" else lab

    def predict(self, depth_m: np.ndarray, postprocess: str | bool = "vote") -> np.ndarray:
        """HxW uint8 labels (0 background, 1 left, 2 right) at the input's resolution.

        ``postprocess``: ``"vote"`` (default; :func:`component_vote`, the best-scoring one in
        docs/segmentation.md), ``"largest"`` (the largest component per hand, thesis §3.3;
        also ``True``) or ``"none"`` (raw argmax; also ``False``)."""
        return upsample_labels(self.postprocess(self.logits(depth_m), postprocess), np.shape(depth_m))


def upsample_labels(lab: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of (h, w) labels to ``shape`` = (H, W)."""
    import cv2

    h, w = shape
    return lab if lab.shape == (h, w) else cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST)
