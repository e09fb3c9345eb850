"""Small shards for the tests of glovelabel.shards: H x W = 48 x 64 frames of random depth,
labels and smooth colour. Imported as ``shard_helpers`` (see conftest.py)."""

from __future__ import annotations

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.shards import ShardMeta, ShardWriter, Status

H, W = 48, 64


def make_meta(rec="rec01", subj="alice", seg=0) -> ShardMeta:
    return ShardMeta(recording_id=rec, subject_id=subj, source_file="/data/rec01.mkv", source_sha256="ab" * 32,
                     intrinsics=Intrinsics(60.0, 61.0, 31.5, 23.5, W, H), depth_unit_m=0.001,
                     depth_range_m=(0.15, 1.5), colour_model={"left": {"h": [100, 130]}, "right": {"h": [170, 10]}},
                     params={"median": 5}, segment_index=seg, source_frame_range=(10, 30))


def make_frames(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        depth = rng.uniform(0.2, 1.4, (H, W)).astype(np.float32)
        depth[rng.random((H, W)) < 0.1] = np.nan
        labels = rng.integers(0, 3, (H, W), dtype=np.uint8)
        # Smooth colour so JPEG error stays small and the tolerance below is meaningful.
        yy, xx = np.mgrid[:H, :W]
        base = rng.integers(40, 200, 3)
        color = np.clip(base + np.stack([xx, yy, xx + yy], -1), 0, 255).astype(np.uint8)
        out.append((depth, labels, color))
    return out


def write_shard(path, frames, color_format="jpeg", compression="lzf", statuses=None, shard_meta=None):
    with ShardWriter(path, shard_meta or make_meta(), color_format=color_format, compression=compression) as w:
        for k, (d, lab, c) in enumerate(frames):
            w.append(d, lab, c, source_index=10 + k, timestamp=0.5 + k / 30,
                     status=statuses[k] if statuses else Status.UNREVIEWED)
    return path
