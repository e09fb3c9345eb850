"""Small review shards: H x W = 96 x 128 frames of two glove-coloured discs (left blue, right
orange) on a grey table, moving smoothly, depth 0.5 m on the hands and 0.9 m behind. Imported
as ``review_helpers`` (see conftest.py)."""

from __future__ import annotations

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.shards import ShardMeta, ShardWriter, Status

H, W = 96, 128
LEFT_RGB, RIGHT_RGB = (30, 60, 200), (230, 120, 20)


def frame(k: int, swap: bool = False):
    """Frame ``k``: (depth m, labels, colour RGB); the left disc at x = 30 + k, the right at 90 - k."""
    yy, xx = np.mgrid[:H, :W]
    depth = np.full((H, W), 0.9, np.float32)
    labels = np.zeros((H, W), np.uint8)
    rgb = np.full((H, W, 3), 120, np.uint8)
    for cls, cx, col in ((1, 30 + k, LEFT_RGB), (2, 90 - k, RIGHT_RGB)):
        disc = (xx - cx) ** 2 + (yy - 48) ** 2 <= 14 ** 2
        labels[disc] = (3 - cls) if swap else cls
        rgb[disc] = col
        depth[disc] = 0.5
    return depth, labels, rgb


def write_review_shard(path, n=8, statuses=None, swap_at=(), rec="rec01", seg=0):
    meta = ShardMeta(recording_id=rec, subject_id="s1", source_file="/data/rec01.mov", source_sha256="cd" * 32,
                     intrinsics=Intrinsics(110.0, 110.0, 63.5, 47.5, W, H), segment_index=seg,
                     params={"label": {"median_ksize": 5, "refine": "none"}})
    with ShardWriter(path, meta, compression="deflate") as w:
        for k in range(n):
            d, lab, c = frame(k, swap=k in swap_at)
            w.append(d, lab, c, source_index=k, timestamp=k / 30,
                     status=statuses[k] if statuses else Status.UNREVIEWED)
    return path
