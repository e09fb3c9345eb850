"""Rewriting a shard with review results: new labels, statuses and rejection reasons for some
frames, everything else copied, the new file replacing the old one atomically.

The reviewer (:mod:`glovelabel.review`) never edits a shard in place: an HDF5 file whose writer
dies mid-write can be left unreadable. Its edits live in a journal until :func:`rewrite_shard`
writes a whole new shard through :class:`~glovelabel.shards.writer.ShardWriter` (so every check
and integrity record the writer makes applies to reviewed shards too), adds the review datasets
below, fsyncs it and renames it over the old file. A process killed at any point leaves either
the old shard or the new one under the shard's name, and at most a hidden temporary file.

Review datasets (optional: shards written by ingest have none; absent means "no reasons, no
kept auto labels"):

- ``review_reason`` (N,) uint8: why a rejected frame was rejected, 0 = no reason given, 1..9
  the reason digit the reviewer pressed; attr ``reasons``: JSON {digit: text} of the names
  the reviewer used (:data:`DEFAULT_REASONS` unless configured).
- ``auto_labels`` (N, H, W) uint8, one frame per chunk, deflate: the labels ingest made, kept
  for frames a person edited, so the reviewer can show "auto vs edit" and reset to the auto
  label after a merge. Only kept frames' chunks are written (the rest take no space).
- ``auto_labels_kept`` (N,) uint8: 1 where ``auto_labels`` holds the frame's auto label.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Mapping

import h5py
import numpy as np

from glovelabel.errors import ShardError
from glovelabel.shards.codecs import decode_jpeg
from glovelabel.shards.complete import repin
from glovelabel.shards.flush import fsync_dir
from glovelabel.shards.integrity import shard_pin
from glovelabel.shards.reader import Shard, open_checked
from glovelabel.shards.schema import DEFAULT_JPEG_QUALITY, Status, attr_str
from glovelabel.shards.writer import ShardWriter

REASON_DATASET = "review_reason"
AUTO_DATASET = "auto_labels"
AUTO_KEPT_DATASET = "auto_labels_kept"
#: reason digit -> text, the reviewer's defaults (a config file can rename them)
DEFAULT_REASONS = {1: "wrong or missing hand", 2: "left/right swapped", 3: "mask leaks into background",
                   4: "hand cut off or occluded", 5: "motion blur", 6: "depth missing or wrong",
                   7: "colour model failed", 8: "duplicate / not useful", 9: "other"}


@dataclass
class ReviewChanges:
    """What a review changes in one shard, by frame index (0-based within the shard).

    ``labels``: HxW uint8 label maps; ``status``: :class:`Status` codes; ``reason``: reason
    digits 0..9; ``auto``: frames whose new labels are themselves automatic (a re-label
    with a re-seeded colour model), so they replace the kept auto label instead of being kept
    beside it.
    """

    labels: dict[int, np.ndarray] = field(default_factory=dict)
    status: dict[int, int] = field(default_factory=dict)
    reason: dict[int, int] = field(default_factory=dict)
    auto: set[int] = field(default_factory=set)
    reasons_text: Mapping[int, str] = field(default_factory=lambda: dict(DEFAULT_REASONS))
    colour_model: dict | None = None  #: a new colour model for the shard's metadata (re-seeded)

    def __bool__(self) -> bool:
        return bool(self.labels or self.status or self.reason or self.colour_model)


@dataclass(frozen=True)
class ReviewExtras:
    """A shard's review datasets: ``reason`` (N,) uint8 digits, ``auto_kept`` (N,) bool."""

    reason: np.ndarray
    auto_kept: np.ndarray


def read_review_extras(path: str | os.PathLike) -> ReviewExtras:
    """The review datasets of the shard at ``path`` (zeros where it has none)."""
    with open_checked(Path(path), "r") as f:
        n = int(f["status"].shape[0])
        reason = f[REASON_DATASET][:].astype(np.uint8) if REASON_DATASET in f else np.zeros(n, np.uint8)
        kept = f[AUTO_KEPT_DATASET][:] > 0 if AUTO_KEPT_DATASET in f else np.zeros(n, bool)
    return ReviewExtras(reason, kept)


def read_auto_labels(path: str | os.PathLike, i: int) -> np.ndarray | None:
    """Frame ``i``'s kept auto label (HxW uint8), or None when the shard keeps none for it (its
    labels are then the auto labels, or it was edited before auto labels were kept)."""
    with open_checked(Path(path), "r") as f:
        if AUTO_KEPT_DATASET not in f or not f[AUTO_KEPT_DATASET][int(i)]:
            return None
        return f[AUTO_DATASET][int(i)]


def _check_changes(src: Shard, changes: ReviewChanges) -> None:
    n = src.n_frames
    for name, d in (("labels", changes.labels), ("status", changes.status), ("reason", changes.reason)):
        bad = [i for i in d if not 0 <= int(i) < n]
        if bad:
            raise ShardError(src.path, f"review {name} for frame {bad[0]}, outside 0..{n - 1}")
    for s in changes.status.values():
        Status.parse(int(s))  # ValueError on an unknown code: a programming error, not user input
    for i, r in changes.reason.items():
        if not 0 <= int(r) <= 9:
            raise ShardError(src.path, f"frame {i}: reason {r} is not a digit 0..9")


def rewrite_shard(path: str | os.PathLike, changes: ReviewChanges,
                  progress: Callable[[int, int], None] | None = None) -> Path:
    """Apply ``changes`` to the shard at ``path`` by writing a new shard and renaming it over the
    old one (see the module); returns ``path``. ``progress(done, total)`` is called per frame.

    A frame whose labels change and whose auto label is not kept yet gets its current labels
    kept as its auto label (unless it is in ``changes.auto``). ShardError on bad changes or an
    unreadable shard; the old file is then untouched.
    """
    path = Path(path)
    src = Shard(path, "r")
    _check_changes(src, changes)
    extras = read_review_extras(path)
    old_pin = shard_pin(path)
    tmp = path.with_name(f".{path.name}.review-merge")  # not *.h5: folder scans never list it
    try:
        _write_copy(src, tmp, changes, progress)
        _add_review_datasets(src, tmp, changes, extras)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        new_pin = shard_pin(tmp)
        os.replace(tmp, path)
        fsync_dir(path.parent)
        if new_pin != old_pin:  # a re-seeded colour model: the run record and manifests follow
            repin(path, old_pin, new_pin)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    finally:
        src.close()
    return path


def _writer_settings(src: Shard) -> dict:
    f = src._file()
    quality = int(f["color"].attrs.get("jpeg_quality", DEFAULT_JPEG_QUALITY)) if "color" in f \
        else DEFAULT_JPEG_QUALITY
    return {"color_format": src.color_format, "compression": attr_str(f.attrs.get("compression", "deflate")),
            "jpeg_quality": quality}


def _write_copy(src: Shard, tmp: Path, changes: ReviewChanges, progress) -> None:
    """Every frame of ``src`` into a new shard at ``tmp`` through ShardWriter: depth as stored,
    colour JPEG bytes unchanged (decoded once, which also proves them readable), labels and
    status from ``changes`` where given."""
    f = src._file()
    status = src.status
    ts, si = src.timestamps, src.source_index
    meta = src.meta if changes.colour_model is None else replace(src.meta, colour_model=changes.colour_model)
    with ShardWriter(tmp, meta, overwrite=True, **_writer_settings(src)) as w:
        for i in range(src.n_frames):
            labels = changes.labels.get(i)
            labels = src.labels(i) if labels is None else np.asarray(labels)
            code = int(changes.status.get(i, status[i]))
            rgb, jpeg = None, None
            if src.color_format == "jpeg":
                jpeg = bytes(f["color"][i])
                try:
                    rgb = decode_jpeg(np.frombuffer(jpeg, np.uint8))
                except ValueError:
                    raise ShardError(src.path, f"frame {i}: colour JPEG is corrupt") from None
            elif src.color_format == "raw":
                rgb = src.color(i)
            w.append_encoded(w.encoder.encode(src.depth_raw(i), labels, rgb, int(si[i]), float(ts[i]), code,
                                              where=src.path, color_jpeg=jpeg))
            if progress is not None:
                progress(i + 1, src.n_frames)


def _add_review_datasets(src: Shard, tmp: Path, changes: ReviewChanges, extras: ReviewExtras) -> None:
    """The review datasets (module docstring) into the new shard ``tmp``, still under its temporary
    name: carried over from ``src``, updated by ``changes``."""
    n, h, w = src.n_frames, src.height, src.width
    reason = extras.reason.copy()
    for i, s in changes.status.items():
        if int(s) != int(Status.REJECTED):
            reason[i] = 0  # a frame no longer rejected has no rejection reason
    for i, r in changes.reason.items():
        reason[i] = int(r)
    kept = extras.auto_kept.copy()
    f_src = src._file()
    with h5py.File(tmp, "r+") as f:
        if "color" in f and "color" in f_src and "n_source_jpeg" in f_src["color"].attrs:
            # the writer counted every copied JPEG as the recording's own; keep the original count
            f["color"].attrs["n_source_jpeg"] = f_src["color"].attrs["n_source_jpeg"]
        elif "color" in f and "n_source_jpeg" in f["color"].attrs:
            f["color"].attrs["n_source_jpeg"] = 0
        d = f.create_dataset(REASON_DATASET, data=reason, chunks=True)
        d.attrs["reasons"] = json.dumps({str(k): v for k, v in sorted(changes.reasons_text.items())})
        auto = f.create_dataset(AUTO_DATASET, (n, h, w), np.uint8, chunks=(1, h, w), compression="gzip",
                                compression_opts=1)
        for i in np.flatnonzero(kept):
            auto[i] = f_src[AUTO_DATASET][i]
        for i in sorted(changes.labels):
            if i in changes.auto:
                kept[i] = False
            elif not kept[i]:
                auto[i] = src.labels(i)
                kept[i] = True
        f.create_dataset(AUTO_KEPT_DATASET, data=kept.astype(np.uint8), chunks=True)
        f.attrs["review_updated"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
