"""Helpers for the synthetic HandSeg study (tools/train_seg.sh).

* ``rects GT.h5``: prints ``FRAME LEFT_RECT RIGHT_RECT`` (X,Y,W,H pixels) of the first frame in
  which both gloves are well visible - it plays the user who draws a rectangle around each
  glove for ``glovelabel ingest --left/--right --seed-frames``.
* ``gt-shards SHARD_DIR GT.h5 OUT_DIR``: copies the ingested shards of a held-out recording
  with the renderer's ground-truth labels in place of the auto labels (status accepted), so
  evaluation measures the network against the truth, not against the auto-labeller.

Run as ``python -m hpe_train.seg.synthdata rects|gt-shards ...``.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from glovelabel.errors import InputError


def _open_gt(gt_path: str | Path):
    import h5py

    try:
        f = h5py.File(gt_path, "r")
    except OSError as e:
        raise InputError(gt_path, f"not a readable HDF5 ground-truth file ({e})") from None
    if "labels" not in f:
        f.close()
        raise InputError(gt_path, "no 'labels' dataset (not a `glovelabel synth` ground-truth file)")
    return f


def seed_rectangles(gt_path: str | Path, min_pixels: int = 800, margin_px: int = 4) -> tuple[int, str, str]:
    """The frame that shows both gloves best (largest smaller glove area, with >= ``min_pixels``
    each and non-overlapping boxes, so each rectangle holds one glove colour), and the two
    glove bounding boxes there as "X,Y,W,H" strings (pixels at the recording resolution,
    ``margin_px`` added): what a user would draw for GrabCut seeding."""
    with _open_gt(gt_path) as f:
        lab = f["labels"]
        h, w = lab.shape[1:]
        best = None
        for i in range(lab.shape[0]):
            frame = lab[i]
            boxes, areas = [], []
            for k in (1, 2):
                ys, xs = np.nonzero(frame == k)
                areas.append(len(xs))
                if len(xs) < min_pixels:
                    break
                boxes.append((max(int(xs.min()) - margin_px, 0), max(int(ys.min()) - margin_px, 0),
                              min(int(xs.max()) + margin_px, w - 1), min(int(ys.max()) + margin_px, h - 1)))
            if len(boxes) < 2:
                continue
            (a0, b0, a1, b1), (c0, d0, c1, d1) = boxes
            if a0 <= c1 and c0 <= a1 and b0 <= d1 and d0 <= b1:
                continue  # boxes overlap: each would contain some of the other glove
            if best is None or min(areas) > best[0]:
                best = (min(areas), i, boxes)
    if best is None:
        raise InputError(gt_path, f"no frame shows both gloves apart with >= {min_pixels} pixels each")
    _, i, boxes = best
    rects = [f"{x0},{y0},{x1 - x0 + 1},{y1 - y0 + 1}" for x0, y0, x1, y1 in boxes]
    return i, rects[0], rects[1]


def write_gt_shards(shard_dir: str | Path, gt_path: str | Path, out_dir: str | Path, force: bool = False) -> list[Path]:
    """For each shard in ``shard_dir`` write ``out_dir/<name>`` with the same depth and frame
    indices but ground-truth labels from ``gt_path`` and status accepted (no colour)."""
    from glovelabel.shards import ShardWriter, Status
    from hpe_train.seg.dataset import discover_shards, open_shards

    paths = discover_shards([shard_dir])
    out = []
    with _open_gt(gt_path) as f:
        lab = f["labels"]
        for src, path in zip(open_shards(paths), paths, strict=True):
            if lab.shape[1:] != (src.height, src.width):
                raise InputError(gt_path, f"labels are {lab.shape[2]}x{lab.shape[1]} but {path} is "
                                          f"{src.width}x{src.height}")
            # a derived shard, not ingest's (which would need ingest's run record beside it to count as
            # complete): its own params schema, the ingest parameters kept under "from"
            meta = replace(src.meta, params={"schema": "hpe_train.seg.gt_shard", "from": src.meta.params,
                                             "labels": f"ground truth from {Path(gt_path).name}"})
            dest = Path(out_dir) / path.name
            with ShardWriter(dest, meta, color_format="none", overwrite=force) as wr:
                for i in range(src.n_frames):
                    j = int(src.source_index[i])
                    wr.append(src.depth_raw(i), lab[j], None, source_index=j, timestamp=float(src.timestamps[i]),
                              status=Status.ACCEPTED)
            out.append(dest)
    return out


def main(argv: list[str]) -> int:
    from glovelabel.cliutil import print_error
    from glovelabel.errors import GloveLabelError

    try:
        if len(argv) == 2 and argv[0] == "rects":
            i, left, right = seed_rectangles(argv[1])
            print(i, left, right)
            return 0
        if len(argv) in (4, 5) and argv[0] == "gt-shards":
            written = write_gt_shards(argv[1], argv[2], argv[3], force="--force" in argv[4:])
            print(f"wrote {len(written)} ground-truth shard(s) to {argv[3]}")
            return 0
    except GloveLabelError as e:
        print_error(str(e))
        return 2
    print_error("usage: python -m hpe_train.seg.synthdata rects GT.h5 | gt-shards SHARD_DIR GT.h5 OUT_DIR [--force]")
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
