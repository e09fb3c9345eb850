"""Run a trained HandSeg checkpoint on depth frames (for demos and pipelines).

    seg = HandSegPredictor("runs/seg/handseg-8/best.pt")
    labels = seg.predict(depth_m)          # HxW uint8 at the input's resolution (component vote)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hpe_train.seg.dataset import normalize_depth, resize_depth
from hpe_train.seg.metrics import component_vote, keep_largest_components

POSTPROCESS = ("vote", "largest", "none")


class HandSegPredictor:
    """A checkpoint's model in eval mode plus its input conventions (size, depth range)."""

    def __init__(self, checkpoint: str | Path, device: str = "cpu"):
        from hpe_train.seg.evaluate import load_model

        self.device = torch.device(device)
        self.model, payload = load_model(checkpoint, self.device)
        cfg = payload["config"]
        self.size = tuple(cfg["size"])  # (width, height) pixels the network runs at
        self.depth_range_m = tuple(cfg["depth_range_m"])
        self.name = cfg["model"]

    @torch.inference_mode()
    def logits(self, depth_m: np.ndarray) -> np.ndarray:
        """(3, h, w) float32 logits at the network size for HxW depth in metres (NaN invalid)."""
        x = normalize_depth(resize_depth(np.asarray(depth_m, np.float32), self.size), *self.depth_range_m)
        return self.model(torch.from_numpy(x)[None, None].to(self.device))[0].float().cpu().numpy()

    def predict(self, depth_m: np.ndarray, postprocess: str | bool = "vote") -> np.ndarray:
        """HxW uint8 labels (0 background, 1 left, 2 right) at the input's resolution.

        ``postprocess``: ``"vote"`` (default; :func:`component_vote`, the best-scoring one in
        docs/segmentation.md), ``"largest"`` (the largest component per hand, thesis §3.3;
        also ``True``) or ``"none"`` (raw argmax; also ``False``)."""
        import cv2

        mode = {True: "largest", False: "none"}.get(postprocess, postprocess)
        if mode not in POSTPROCESS:
            raise ValueError(f"postprocess must be one of {', '.join(POSTPROCESS)}, got {postprocess!r}")
        logits = self.logits(depth_m)
        if mode == "vote":
            e = np.exp(logits - logits.max(0, keepdims=True))
            lab = component_vote(e / e.sum(0, keepdims=True))
        else:
            lab = logits.argmax(0).astype(np.uint8)
            if mode == "largest":
                lab = keep_largest_components(lab)
        h, w = np.shape(depth_m)
        return lab if lab.shape == (h, w) else cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST)
