"""Segmentation datasets over glovelabel HDF5 shards.

A :class:`SegDataset` indexes (shard, frame) pairs; each item reads ONE frame from its shard
(the shard's HDF5 file is opened lazily in each DataLoader worker), resizes it to the network
size (default 320x240), optionally augments it, and normalises depth by thesis eq. (1).

Frames used: accepted and edited ones; ``include_unreviewed`` admits unreviewed (auto-labelled)
frames too; rejected frames never. Splits are by recording (never frames of one recording on
both sides) or leave-one-recording / leave-one-subject out.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M
from glovelabel.errors import ShardError, TrainingError
from glovelabel.shards import Status, find_shards, open_shard
from hpe_train.seg.augment import AugmentParams, augment_crop, augment_pair

#: Network input size (width, height) in pixels: the thesis's 640x480 halved.
DEFAULT_SIZE = (320, 240)


def normalize_depth(depth_m: np.ndarray, d_min: float = DEPTH_MIN_M, d_max: float = DEPTH_MAX_M) -> np.ndarray:
    """Thesis eq. (1): (d - d_min) / (d_max - d_min) for d in [d_min, d_max] metres, else -1
    (also for NaN). Returns float32 of the same shape."""
    d = np.asarray(depth_m, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        inside = (d >= d_min) & (d <= d_max)
    return np.where(inside, (d - d_min) / (d_max - d_min), -1.0).astype(np.float32)


def _nearest(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize to ``size`` = (width, height); integer downscales are a strided
    slice (the pixels cv2's INTER_NEAREST picks, without its thread pool)."""
    import cv2

    h, w = img.shape[:2]
    W, H = size
    if (w, h) == (W, H):
        return img
    if w % W == 0 and h % H == 0 and w // W == h // H:
        return np.ascontiguousarray(img[:: h // H, :: w // W])
    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST)


def resize_depth(depth_m: np.ndarray, size: tuple[int, int], mode: str = "nearest") -> np.ndarray:
    """Resize HxW depth (metres, NaN invalid) to ``size`` = (width, height) pixels.

    ``nearest`` keeps every value a real measurement (no mixed hand/background depths) and
    stays aligned with nearest-resized labels; ``area`` averages the valid pixels of each
    source block (NaN where fewer than half are valid)."""
    import cv2

    if depth_m.shape[::-1] == tuple(size):
        return depth_m.astype(np.float32, copy=False)
    if mode == "nearest":
        return _nearest(depth_m.astype(np.float32, copy=False), size)
    if mode == "area":
        valid = np.isfinite(depth_m)
        filled = np.where(valid, depth_m, 0).astype(np.float32)
        s = cv2.resize(filled, size, interpolation=cv2.INTER_AREA)
        frac = cv2.resize(valid.astype(np.float32), size, interpolation=cv2.INTER_AREA)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(frac >= 0.5, s / np.maximum(frac, 1e-6), np.nan).astype(np.float32)
    raise ValueError(f"unknown depth resize mode {mode!r} (nearest or area)")


def resize_labels(labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of HxW uint8 labels to ``size`` = (width, height)."""
    return _nearest(labels, size)


def discover_shards(paths: Sequence[str | os.PathLike], allow_incomplete: bool = False) -> list[Path]:
    """Shard files named by ``paths`` (``--data``): ``*.h5`` files as given, folders searched
    recursively (``*.partial`` leftovers of killed writers are skipped) and ``manifest.json``
    files (exactly the shards listed), in the order given, each once; see
    :func:`glovelabel.shards.find_shards`. ShardError (an InputError) names a path that is
    missing or finds nothing, or (unless ``allow_incomplete``: then a warning on stderr) says
    what makes the set incomplete (an unfinished ingest, say); TrainingError when no path is
    given."""
    paths = list(paths)
    if not paths:
        raise TrainingError("no shards given (pass --data SHARD.h5, a folder of shards or a manifest.json)")
    return find_shards(paths, allow_incomplete=allow_incomplete, on_incomplete=_warn_incomplete)


def _warn_incomplete(problems: list[str]) -> None:
    print(f"warning: training on an incomplete shard set ({len(problems)} problem(s)): {problems[0]}",
          file=sys.stderr)


def open_shards(paths: Sequence[str | os.PathLike], allow_incomplete: bool = False):
    """Open every shard named by ``paths`` (see :func:`discover_shards`; ShardError names a bad
    file) and check they share one frame size. Returns the list of Shard objects."""
    shards = [open_shard(p) for p in discover_shards(paths, allow_incomplete)]
    sizes = {(s.width, s.height) for s in shards}
    if len(sizes) > 1:
        first = shards[0]
        other = next(s for s in shards if (s.width, s.height) != (first.width, first.height))
        raise TrainingError(f"shards have different resolutions: {first.path} is {first.width}x{first.height} "
                            f"but {other.path} is {other.width}x{other.height}; train on one resolution at a time")
    return shards


@dataclass(frozen=True)
class FrameRef:
    """One training/evaluation frame: index into the shard list, frame index inside the shard."""

    shard: int
    frame: int


def select_frames(shards, include_unreviewed: bool = False, shard_ids: Sequence[int] | None = None) -> list[FrameRef]:
    """Accepted + edited frames (and unreviewed ones with ``include_unreviewed``) of the shards
    ``shard_ids`` (default all). Raises TrainingError when none qualifies."""
    wanted = [Status.ACCEPTED, Status.EDITED] + ([Status.UNREVIEWED] if include_unreviewed else [])
    ids = range(len(shards)) if shard_ids is None else shard_ids
    refs = [FrameRef(i, int(k)) for i in ids for k in shards[i].frames_with_status(wanted)]
    if not refs:
        counts = {"unreviewed": 0, "rejected": 0}
        for i in ids:
            c = shards[i].status_counts()
            for k in counts:
                counts[k] += c[k]
        hint = (" pass --include-unreviewed to use auto-labelled (unreviewed) frames, or review them with "
                "`glovelabel review`" if counts["unreviewed"] and not include_unreviewed else "")
        raise TrainingError(f"no accepted or edited frames in {len(list(ids))} shard(s) "
                            f"({counts['unreviewed']} unreviewed, {counts['rejected']} rejected);{hint}")
    return refs


@dataclass(frozen=True)
class Split:
    """Shard indices on each side of a split, and the recording ids held out."""

    train: tuple[int, ...]
    val: tuple[int, ...]
    val_recordings: tuple[str, ...]


def split_by_recording(shards, val_recordings: Sequence[str] | None = None, val_fraction: float = 0.0,
                       seed: int = 0) -> Split:
    """Hold out whole recordings: those named in ``val_recordings``, or else a seeded random
    ``val_fraction`` of the recordings (at least one when the fraction is > 0)."""
    recs = sorted({s.meta.recording_id for s in shards})
    if val_recordings:
        unknown = sorted(set(val_recordings) - set(recs))
        if unknown:
            raise TrainingError(f"--val-recordings {', '.join(unknown)} not found; the shards hold "
                                f"recordings {', '.join(recs)}")
        held = sorted(set(val_recordings))
    elif val_fraction > 0:
        if len(recs) < 2:
            raise TrainingError(f"only one recording ({recs[0]}) in the shards: cannot hold out a recording "
                                "for validation; add recordings or pass --val-fraction 0")
        n = min(len(recs) - 1, max(1, round(val_fraction * len(recs))))
        held = sorted(np.random.default_rng(seed).choice(recs, size=n, replace=False).tolist())
    else:
        held = []
    train = tuple(i for i, s in enumerate(shards) if s.meta.recording_id not in held)
    val = tuple(i for i, s in enumerate(shards) if s.meta.recording_id in held)
    if not train:
        raise TrainingError("every recording is held out for validation; nothing left to train on")
    return Split(train, val, tuple(held))


def leave_one_out(shards, key: str = "recording") -> list[tuple[str, Split]]:
    """One split per recording (``key="recording"``) or subject (``key="subject"``): that
    group is the test side, everything else the training side."""
    attr = {"recording": "recording_id", "subject": "subject_id"}[key]
    groups = sorted({getattr(s.meta, attr) for s in shards})
    if len(groups) < 2:
        raise TrainingError(f"leave-one-{key}-out needs at least 2 {key}s, found {len(groups)}")
    folds = []
    for g in groups:
        val = tuple(i for i, s in enumerate(shards) if getattr(s.meta, attr) == g)
        train = tuple(i for i in range(len(shards)) if i not in val)
        folds.append((g, Split(train, val, tuple(sorted({shards[i].meta.recording_id for i in val})))))
    return folds


def _checked_labels(shard, i: int) -> np.ndarray:
    """Frame ``i``'s labels, ShardError naming the shard when a value is outside {0, 1, 2} (the
    loss would fail on it with a device-side index error instead)."""
    labels = shard.labels(i)
    top = int(labels.max(initial=0))
    if top > 2:
        raise ShardError(shard.path, f"frame {i}: label value {top} outside 0-2 (0 background, 1 left, 2 right); "
                                     "glovelabel validate lists every such frame")
    return labels


class SegDataset(torch.utils.data.Dataset):
    """(depth, labels) items for HandSeg.

    Item k: ``x`` float32 (1, H, W) depth normalised by eq. (1), ``y`` int64 (H, W) labels, at
    ``size`` = (W, H) pixels (default 320x240). With ``augment`` set, frame k in epoch e gets
    the transform drawn from ``default_rng([seed, e, k])``: a function of (seed, epoch, index)
    only, so resumed and multi-worker runs see exactly the same samples. ``crop`` = (W, H)
    makes training items windows of that size instead (:func:`augment_crop`).

    ``cache=True`` keeps each frame, resized, in memory after its first read (stored depth
    units, uint16: 154 KB per 320x240 frame with labels), so later epochs skip the HDF5 read
    and decompression; each DataLoader worker holds its own cache, so use it with workers=0
    or persistent workers."""

    def __init__(self, shards, refs: Sequence[FrameRef], size: tuple[int, int] = DEFAULT_SIZE,
                 augment: AugmentParams | None = None, seed: int = 0,
                 depth_range_m: tuple[float, float] = (DEPTH_MIN_M, DEPTH_MAX_M), depth_resize: str = "nearest",
                 cache: bool = False, crop: tuple[int, int] | None = None):
        self.shards = list(shards)
        self.crop = tuple(crop) if crop else None  # (W, H) training window, see augment_crop
        self.refs = list(refs)
        self.size = tuple(size)
        self.augment = augment
        self.seed = int(seed)
        self.depth_range_m = tuple(depth_range_m)
        self.depth_resize = depth_resize
        self.epoch = 0
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, float]] | None = {} if cache else None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.refs)

    def raw(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame k resized but not augmented or normalised: depth (H, W) metres, labels (H, W)."""
        r = self.refs[k]
        s = self.shards[r.shard]
        if self.depth_resize != "nearest":
            return resize_depth(s.depth(r.frame), self.size, self.depth_resize), \
                resize_labels(_checked_labels(s, r.frame), self.size)
        hit = self._cache.get(k) if self._cache is not None else None
        if hit is None:
            # Nearest-neighbour resizing commutes with the unit conversion, so it runs on the stored
            # uint16 and the cache holds the compact form.
            hit = (_nearest(s.depth_raw(r.frame), self.size), resize_labels(_checked_labels(s, r.frame), self.size),
                   s.depth_unit_m)
            if self._cache is not None:
                self._cache[k] = hit
        raw, labels, unit = hit
        return np.where(raw > 0, raw.astype(np.float32) * np.float32(unit), np.float32(np.nan)), labels

    def __getitem__(self, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        depth, labels = self.raw(k)
        if self.crop is not None:
            depth, labels = augment_crop(depth, labels, np.random.default_rng([self.seed, self.epoch, k]),
                                         self.augment, self.crop)
        elif self.augment is not None:
            depth, labels = augment_pair(depth, labels, np.random.default_rng([self.seed, self.epoch, k]),
                                         self.augment)
        x = normalize_depth(depth, *self.depth_range_m)
        return torch.from_numpy(x)[None], torch.from_numpy(labels.astype(np.int64))

    def describe(self) -> dict:
        """Counts for logs and reports: frames, shards, recordings."""
        used = sorted({r.shard for r in self.refs})
        return {"frames": len(self.refs), "shards": len(used),
                "recordings": sorted({self.shards[i].meta.recording_id for i in used})}
