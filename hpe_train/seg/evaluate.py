"""Evaluate a HandSeg checkpoint on shards: one global confusion matrix over all test pixels,
scores raw, with the thesis's largest-component post-processing and with the component vote,
sample predictions for the report."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hpe_train import __version__, engine
from hpe_train.checkpoint import load_model as load_task_model
from hpe_train.seg.dataset import SegDataset, open_shards, select_frames
from hpe_train.seg.metrics import SegConfusion, SegScores, component_vote, keep_largest_components


@dataclass(frozen=True)
class Samples:
    """A few evaluated frames for the picture grid: normalised depth input (N, H, W) float32,
    ground truth, raw prediction, largest-component and component-vote predictions (N, H, W)
    uint8, frame names."""

    depth: np.ndarray
    truth: np.ndarray
    pred: np.ndarray
    post: np.ndarray
    vote: np.ndarray
    names: tuple[str, ...]


@dataclass(frozen=True)
class EvalResult:
    """Scores of the raw argmax, the largest component per hand (thesis) and the component vote."""

    raw: SegScores
    post: SegScores
    vote: SegScores
    info: dict
    samples: Samples


def load_model(checkpoint: str | Path, device: torch.device | str = "cpu"):
    """Rebuild the HandSeg model a checkpoint was trained as and load its weights; returns
    (model, payload). A pose checkpoint is refused with one line."""
    return load_task_model(checkpoint, "seg", device)


def predict_probs(model: torch.nn.Module, x: torch.Tensor, tta_flip: bool = False) -> torch.Tensor:
    """Softmax (N, 3, H, W) float32 of normalised depth ``x`` (N, 1, H, W); with ``tta_flip`` the
    mean of the frame's and the mirrored frame's softmax, the latter un-mirrored with the left and
    right channels swapped (a mirrored left hand is a right hand)."""
    probs = torch.softmax(model(x).float(), 1)
    if tta_flip:
        mirrored = torch.softmax(model(x.flip(-1)).float(), 1).flip(-1)[:, [0, 2, 1]]
        probs = (probs + mirrored) / 2
    return probs


def evaluate(checkpoint: str | Path, data: list[str], *, include_unreviewed: bool = False, batch_size: int = 16,
             workers: int = 0, device: str = "auto", n_samples: int = 6, median_ksize: int = 0,
             split_fraction: float = 0.25, tta_flip: bool = False, progress: bool = True,
             allow_incomplete: bool = False) -> EvalResult:
    """Run the checkpoint's model over every accepted/edited (optionally unreviewed) frame of
    the shards ``data``; frames are resized to the training size (320x240 by default).
    ``tta_flip`` averages the softmax of the frame and of its mirror image (left/right channels
    swapped back), which doubles the network time. An incomplete shard set is refused unless
    ``allow_incomplete`` (the scores would describe part of the test data)."""
    ctx = engine.setup_distributed(device)
    model, payload = load_model(checkpoint, ctx.device)
    cfg = payload["config"]
    shards = open_shards(data, allow_incomplete)
    refs = select_frames(shards, include_unreviewed)
    ds = SegDataset(shards, refs, tuple(cfg["size"]), None, 0, tuple(cfg["depth_range_m"]),
                    cfg.get("depth_resize", "nearest"))
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=workers)
    pick = set(np.linspace(0, len(ds) - 1, min(n_samples, len(ds))).round().astype(int).tolist())
    raw, post, vote = SegConfusion(), SegConfusion(), SegConfusion()
    sample_rows: list[tuple] = []
    k = 0
    t_net = 0.0
    with torch.inference_mode(), _progress(progress, len(loader)) as advance:
        for x, y in loader:
            t0 = time.perf_counter()
            with engine.autocast(ctx):
                probs = predict_probs(model, x.to(ctx.device), tta_flip).cpu()
            t_net += time.perf_counter() - t0
            pred = probs.argmax(1)
            raw.update(pred, y)
            pred_np = pred.numpy().astype(np.uint8)
            post_np = np.stack([keep_largest_components(p, median_ksize=median_ksize) for p in pred_np])
            post.update(torch.from_numpy(post_np), y)
            probs_np = probs.numpy()
            vote_np = np.stack([component_vote(p, split_fraction) for p in probs_np])
            vote.update(torch.from_numpy(vote_np), y)
            for j in range(len(x)):
                if k + j in pick:
                    r = refs[k + j]
                    name = f"{shards[r.shard].meta.recording_id}#{int(shards[r.shard].source_index[r.frame])}"
                    sample_rows.append((x[j, 0].numpy(), y[j].numpy().astype(np.uint8), pred_np[j], post_np[j],
                                        vote_np[j], name))
            k += len(x)
            advance()
    train_recs = set((cfg.get("train_data") or {}).get("recordings", []))
    test_recs = sorted({s.meta.recording_id for s in shards})
    info = {
        "checkpoint": str(checkpoint), "model": cfg["model"], "epoch": payload.get("epoch"),
        "trained_tool_version": payload.get("tool_version"), "tool_version": __version__,
        "data": [str(p) for p in data], "frames": len(ds), "shards": len(shards), "recordings": test_recs,
        "include_unreviewed": include_unreviewed, "input_size": list(cfg["size"]),
        "overlap_with_training": sorted(train_recs & set(test_recs)),
        "postprocess": {"largest_component_per_hand": True, "median_ksize": median_ksize,
                        "component_vote": {"split_fraction": split_fraction}, "tta_flip": tta_flip},
        "net_ms_per_frame": 1000.0 * t_net / max(len(ds), 1), "device": str(ctx.device), "batch_size": batch_size,
    }
    return EvalResult(raw.compute(), post.compute(), vote.compute(), info, _samples(sample_rows, tuple(cfg["size"])))


def _samples(rows: list, size: tuple[int, int]) -> Samples:
    """The picture grid's frames at the network ``size`` (width, height); none (``--samples 0``)
    gives empty (0, H, W) arrays."""
    if not rows:
        w, h = size
        return Samples(np.empty((0, h, w), np.float32), *(np.empty((0, h, w), np.uint8) for _ in range(4)),
                       names=())
    return Samples(*(np.stack([r[i] for r in rows]) for i in range(5)), names=tuple(r[5] for r in rows))


class _progress:
    def __init__(self, enabled: bool, total: int):
        self.enabled, self.total = enabled, total

    def __enter__(self):
        if not self.enabled:
            return lambda: None
        from rich.progress import Progress

        self.p = Progress()
        self.p.__enter__()
        t = self.p.add_task("evaluate", total=self.total)
        return lambda: self.p.advance(t)

    def __exit__(self, *exc):
        if self.enabled:
            self.p.__exit__(*exc)
