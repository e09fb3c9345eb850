"""Helpers for the synthetic HandSeg study (tools/train_seg.sh).

* ``rects GT.h5``: prints ``FRAME LEFT_RECT RIGHT_RECT`` (X,Y,W,H pixels) of the first frame in
  which both gloves are well visible - it plays the user who draws a rectangle around each
  glove for ``glovelabel ingest --left/--right --seed-frames``.
* ``gt-shards SHARD_DIR GT.h5 OUT_DIR``: copies the ingested shards of a held-out recording
  with the renderer's ground-truth labels in place of the auto labels (status accepted), so
  evaluation measures the network against the truth, not against the auto-labeller.
* ``render-shards OUT_DIR --recordings N --frames F --seed S``: renders N synthetic scenes
  straight into seg shards with the renderer's ground-truth labels (no video, no ingest), at
  the network's 320x240, each recording with its own randomly drawn sensor model
  (:func:`random_sensor`): the training data of the shipped HandSeg (tools/train_models.sh).

Run as ``python -m hpe_train.seg.synthdata rects|gt-shards|render-shards ...``.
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


#: Size the shipped models' seg data is rendered at (the network's input, so no resize).
RENDER_SIZE = (320, 240)


def random_sensor(rng: np.random.Generator, base):
    """A :class:`~glovelabel.synth.sensor.SensorModel` drawn around ``base`` for one recording.

    Half the recordings look like structured light (projector shadow, coarse disparity steps),
    half like time of flight (no shadow, flying pixels mixed between foreground and background
    at edges, fine steps); both get random noise, a little edge dropout and small holes. Real sensors
    differ this much (the files in ../shared/data/real: docs/demo.md), and a network that saw
    only one noise model learns its artefacts."""
    from dataclasses import replace as _replace

    tof = bool(rng.random() < 0.5)
    return _replace(
        base,
        shadow=not tof,
        disparity_step_px=float(rng.choice([1 / 32, 1 / 16, 1 / 8])) / (2.0 if tof else 1.0),
        disparity_noise_px=float(rng.uniform(0.02, 0.09)),
        # Real sensors keep 93-99.6 % of the edge band (docs/demo.md, depthstats): 0.2-0.9 made
        # half the band a hole, so the drawn dropout stays low.
        edge_dropout_p=float(rng.uniform(0.0, 0.15)),
        speckle_holes=int(rng.integers(0, 16)),
        speckle_radius_px=float(rng.uniform(2.0, 5.0)),
        flying_pixel_p=float(rng.uniform(0.3, 0.9)) if tof else float(rng.uniform(0.0, 0.2)),
    )


def render_shards(out_dir: str | Path, recordings: int, frames: int, seed: int, prefix: str = "synth-mix",
                  size: tuple[int, int] = RENDER_SIZE, progress: bool = True) -> list[Path]:
    """Render ``recordings`` scenes of ``frames`` frames into ``out_dir/<prefix>-NN.h5``.

    Recording NN uses seed ``seed + NN``, the ``easy`` scene for even and ``hard`` for odd NN,
    and a sensor from :func:`random_sensor`; labels are the renderer's ground truth (status
    accepted). A shard already there is kept, so a rerun after a kill continues (each shard is
    written to a partial file and renamed when complete)."""
    from dataclasses import replace as _replace

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from glovelabel.shards import ShardMeta, ShardWriter, Status
    from glovelabel.synth.scene import DEFAULT_INTRINSICS, SyntheticSequence, get_preset

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    w, h = size
    intr = DEFAULT_INTRINSICS.resized(w, h)
    todo = [k for k in range(recordings) if not (out_dir / f"{prefix}-{k:02d}.h5").exists()]
    written = []
    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*cols, disable=not progress) as bar:
        task = bar.add_task(f"render {out_dir}", total=len(todo) * frames)
        for k in todo:
            rec_seed = seed + k
            base = get_preset("easy" if k % 2 == 0 else "hard")
            preset = _replace(base, sensor=random_sensor(np.random.default_rng([rec_seed, 77]), base.sensor))
            seq = SyntheticSequence(preset, rec_seed, frames, intr)
            rec = f"{prefix}-{k:02d}"
            meta = ShardMeta(recording_id=rec, subject_id=f"synth-{rec_seed}", source_file=f"render:{rec}",
                             source_sha256="", intrinsics=intr,
                             params={"labels": "renderer ground truth", "scene": base.name, "seed": rec_seed,
                                     "sensor": {k2: v for k2, v in vars(seq.sensor).items()}})
            dest = out_dir / f"{rec}.h5"
            with ShardWriter(dest, meta, color_format="none", overwrite=False) as wr:
                for f in seq:
                    wr.append(f.depth, f.labels, None, source_index=f.index, timestamp=f.timestamp,
                              status=Status.ACCEPTED)
                    bar.advance(task)
            written.append(dest)
    return written


def _render_main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m hpe_train.seg.synthdata render-shards")
    ap.add_argument("out_dir")
    ap.add_argument("--recordings", type=int, required=True)
    ap.add_argument("--frames", type=int, required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--prefix", default="synth-mix")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.recordings < 1 or a.frames < 1 or a.seed < 0:
        from glovelabel.errors import ConfigError

        raise ConfigError("--recordings and --frames must be >= 1 and --seed >= 0")
    done = render_shards(a.out_dir, a.recordings, a.frames, a.seed, a.prefix, progress=not a.quiet)
    print(f"rendered {len(done)} shard(s) into {a.out_dir} ({a.recordings} wanted)")
    return 0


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
        if argv and argv[0] == "render-shards":
            return _render_main(argv[1:])
    except GloveLabelError as e:
        print_error(str(e))
        return 2
    print_error("usage: python -m hpe_train.seg.synthdata rects GT.h5 | gt-shards SHARD_DIR GT.h5 OUT_DIR [--force]"
                " | render-shards OUT_DIR --recordings N --frames F --seed S")
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
