"""Tiny synthetic shards for HandSeg tests: two blob 'hands' at 0.5 m in front of a 1.0 m wall."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from glovelabel.camera import Intrinsics
from glovelabel.shards import ShardMeta, ShardWriter, Status

torch.set_num_threads(1)

H, W = 48, 64


def blob_frame(rng: np.random.Generator, h: int = H, w: int = W):
    """Depth (metres, NaN holes) and labels: a left-hand blob in the left half, a right-hand blob
    in the right half, each an ellipse ~0.5 m away; the background wall at ~1.0 m."""
    yy, xx = np.mgrid[:h, :w]
    depth = np.full((h, w), 1.0, np.float32) + rng.normal(0, 0.005, (h, w)).astype(np.float32)
    labels = np.zeros((h, w), np.uint8)
    for lab, cx in ((1, rng.uniform(0.15, 0.35) * w), (2, rng.uniform(0.65, 0.85) * w)):
        cy = rng.uniform(0.3, 0.7) * h
        ry, rx = rng.uniform(0.12, 0.2) * h, rng.uniform(0.08, 0.12) * w
        m = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1
        depth[m] = 0.5 + rng.normal(0, 0.005, m.sum())
        labels[m] = lab
    depth[rng.random((h, w)) < 0.02] = np.nan
    return depth, labels


def write_blob_shard(path, recording_id: str, n: int, seed: int, status=Status.ACCEPTED, h: int = H, w: int = W,
                     subject_id: str = "s1"):
    """Write a complete shard of ``n`` blob frames; returns its path."""
    meta = ShardMeta(recording_id=recording_id, subject_id=subject_id, source_file=f"{recording_id}.mkv",
                     source_sha256="0" * 64, intrinsics=Intrinsics(50.0, 50.0, w / 2, h / 2, w, h))
    rng = np.random.default_rng(seed)
    with ShardWriter(path, meta, color_format="none") as wr:
        for k in range(n):
            d, lab = blob_frame(rng, h, w)
            st = status[k] if isinstance(status, (list, tuple)) else status
            wr.append(d, lab, None, source_index=k, timestamp=k / 30, status=st)
    return path


@pytest.fixture
def blob_shards(tmp_path):
    """Three recordings (rec-a, rec-b train; rec-c held out) of 8 accepted frames each, in tmp/shards."""
    d = tmp_path / "shards"
    d.mkdir()
    return [write_blob_shard(d / f"rec-{r}.h5", f"rec-{r}", 8, seed=i) for i, r in enumerate("abc")]


@pytest.fixture
def make_shard():
    """``make_shard(path, recording_id, n, seed, status=..., h=..., w=...)`` -> path (see write_blob_shard)."""
    return write_blob_shard


@pytest.fixture
def make_frame():
    """``make_frame(rng, h=48, w=64)`` -> (depth metres, labels) of the blob scene."""
    return blob_frame
