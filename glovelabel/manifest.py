"""Shard manifests: ``manifest.json`` beside a set of shards, and per-shard summaries.

A manifest lists each shard (path relative to the manifest's folder) with its recording and
subject ids, frame count, frame size and status counts, so splits (leave-one-subject-out)
can be planned without opening every shard. It is an index, not the data: shards stay
self-describing and the manifest can always be rebuilt with :func:`write_manifest`.

Reading one (:func:`read_manifest`) and turning shard arguments into files
(:func:`expand_shard_paths`, :func:`load_shards`) is :mod:`glovelabel.shards.find`'s, the one
way every command finds shards; they are re-exported here.
"""

from __future__ import annotations

import hashlib
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable

from glovelabel import __version__
from glovelabel.atomic import write_json
from glovelabel.errors import InputError, ShardError
from glovelabel.shards import (
    CLASS_NAMES,
    MANIFEST_NAME,
    MANIFEST_SCHEMA,
    MANIFEST_VERSION,
    Shard,
    Status,
    expand_shard_paths,
    load_shards,
    open_shard,
    read_manifest,
    shards_in_folder,
)
from glovelabel.shards.complete import incomplete_error, set_problems
from glovelabel.shards.integrity import shard_pin

__all__ = ["MANIFEST_NAME", "MANIFEST_SCHEMA", "MANIFEST_VERSION", "build_manifest", "expand_shard_paths",
           "file_sha256", "load_shards", "read_manifest", "shard_summary", "summary_totals", "write_manifest"]


def file_sha256(path: str | os.PathLike, block: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def build_manifest(shard_paths: Iterable[str | os.PathLike], *, root: str | os.PathLike | None = None,
                   sha256: bool = False, incomplete: list[str] | None = None) -> dict:
    """Manifest dict for ``shard_paths`` (opened to read their metadata and status).

    Paths are stored relative to ``root`` (the manifest's folder) when they lie under it.
    Each entry carries the shard's pin (frame count, source range, metadata and source-index
    digests: :func:`glovelabel.shards.integrity.shard_pin`), which readers check.
    ``incomplete``: the problems that make the set incomplete (recorded with ``complete:
    false``); None or [] means complete. ``sha256=True`` also hashes every shard file (slow for
    large datasets; it changes with review edits, so readers do not check it).
    """
    root_p = Path(root).resolve() if root is not None else None
    entries = []
    totals = {"shards": 0, "frames": 0, "status": {s.label: 0 for s in Status}}
    for p in sorted(Path(p) for p in shard_paths):
        with open_shard(p) as s:
            counts = s.status_counts()
            rel = str(p)
            if root_p is not None:
                try:
                    rel = p.resolve().relative_to(root_p).as_posix()
                except ValueError:
                    rel = str(p.resolve())
            entry = {
                "file": rel,
                "recording_id": s.meta.recording_id,
                "subject_id": s.meta.subject_id,
                "segment_index": s.meta.segment_index,
                "n_frames": s.n_frames,
                "height": s.height,
                "width": s.width,
                "status": counts,
            }
        pin = shard_pin(p)
        entry.update({k: pin[k] for k in ("source_frame_range", "meta_sha256", "source_index_sha256")})
        if sha256:
            entry["sha256"] = file_sha256(p)
        entries.append(entry)
        totals["shards"] += 1
        totals["frames"] += entry["n_frames"]
        for k, v in counts.items():
            totals["status"][k] += v
    return {
        "schema": MANIFEST_SCHEMA,
        "schema_version": MANIFEST_VERSION,
        "tool_version": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "complete": not incomplete,
        **({"incomplete": list(incomplete)} if incomplete else {}),
        "shards": entries,
        "totals": totals,
        "subjects": sorted({e["subject_id"] for e in entries}),
        "recordings": sorted({e["recording_id"] for e in entries}),
    }


def write_manifest(directory: str | os.PathLike, *, sha256: bool = False, allow_incomplete: bool = False,
                   finishing: Iterable[str] = ()) -> Path:
    """Scan ``directory`` (recursively) for shards and write ``directory/manifest.json`` atomically.

    An incomplete set (an unfinished ingest, a partial file, a live writer:
    :func:`glovelabel.shards.complete.set_problems`) is refused with IncompleteSetError, or with
    ``allow_incomplete`` written with ``complete: false`` and its problems. ``finishing``:
    recording ids whose run is completing now (ingest writes the manifest just before its run
    record)."""
    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, "not a directory")
    paths = shards_in_folder(d)
    if not paths:
        raise ShardError(d, "no shards (*.h5) found")
    problems = set_problems([d], paths, finishing=finishing, manifests=False)
    if problems and not allow_incomplete:
        raise incomplete_error(problems)
    out = d / MANIFEST_NAME
    write_json(out, build_manifest(paths, root=d, sha256=sha256, incomplete=problems))
    return out


def shard_summary(shard: Shard) -> dict:
    """JSON-friendly description of one shard: ids, size, statuses, class pixel counts/fractions.

    Pixel counts are over all frames (one label chunk read at a time); fractions are of all
    pixels, background + left + right = 1 (0 for an empty shard).
    """
    counts = shard.label_counts().sum(axis=0)
    total = int(counts.sum())
    m = shard.meta
    return {
        "path": str(shard.path),
        "recording_id": m.recording_id,
        "subject_id": m.subject_id,
        "segment_index": m.segment_index,
        "n_frames": shard.n_frames,
        "height": shard.height,
        "width": shard.width,
        "status": shard.status_counts(),
        "class_pixels": {name: int(c) for name, c in zip(CLASS_NAMES, counts, strict=True)},
        "class_fractions": {name: (float(c) / total if total else 0.0) for name, c in zip(CLASS_NAMES, counts, strict=True)},
        "color_format": shard.color_format,
        "colour_model": m.colour_model,
        "intrinsics": m.intrinsics.to_dict(),
        "depth_unit_m": shard.depth_unit_m,
        "depth_range_m": list(m.depth_range_m),
        "source_file": m.source_file,
        "source_sha256": m.source_sha256,
        "source_frame_range": list(m.source_frame_range),
        "tool_version": m.tool_version,
        "created": m.created,
        "params": m.params,
        "quality": _quality_summary(shard),
    }


def _quality_summary(shard: Shard) -> dict | None:
    """:func:`glovelabel.quality.summary` of the shard's quality rows; None for a shard
    without them (written before they existed, or by a tool)."""
    from glovelabel.quality import summary

    q = shard.quality()
    return None if q is None else summary(q, shard.source_index)


def summary_totals(summaries: list[dict]) -> dict:
    """Totals over :func:`shard_summary` dicts: shards, frames, statuses, class pixels/fractions."""
    status = {s.label: 0 for s in Status}
    pixels = {name: 0 for name in CLASS_NAMES}
    for s in summaries:
        for k, v in s["status"].items():
            status[k] += v
        for k, v in s["class_pixels"].items():
            pixels[k] += v
    total = sum(pixels.values())
    return {
        "shards": len(summaries),
        "frames": sum(s["n_frames"] for s in summaries),
        "status": status,
        "class_pixels": pixels,
        "class_fractions": {k: (v / total if total else 0.0) for k, v in pixels.items()},
        "recordings": sorted({s["recording_id"] for s in summaries}),
        "subjects": sorted({s["subject_id"] for s in summaries}),
    }
