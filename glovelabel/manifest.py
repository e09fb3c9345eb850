"""Shard manifests: ``manifest.json`` beside a set of shards, and expanding shard arguments.

A manifest lists each shard (path relative to the manifest's folder) with its recording and
subject ids, frame count, frame size and status counts, so splits (leave-one-subject-out)
can be planned without opening every shard. It is an index, not the data: shards stay
self-describing and the manifest can always be rebuilt with :func:`write_manifest`.
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable

from glovelabel import __version__
from glovelabel.atomic import write_json
from glovelabel.errors import InputError, ShardError
from glovelabel.shards import CLASS_NAMES, PARTIAL_SUFFIX, Shard, Status, open_shard

MANIFEST_NAME = "manifest.json"
MANIFEST_SCHEMA = "glovelabel.seg.manifest"
MANIFEST_VERSION = 1


def file_sha256(path: str | os.PathLike, block: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def build_manifest(shard_paths: Iterable[str | os.PathLike], *, root: str | os.PathLike | None = None,
                   sha256: bool = False) -> dict:
    """Manifest dict for ``shard_paths`` (opened to read their metadata and status).

    Paths are stored relative to ``root`` (the manifest's folder) when they lie under it.
    ``sha256=True`` also hashes every shard file (slow for large datasets).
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
        "shards": entries,
        "totals": totals,
        "subjects": sorted({e["subject_id"] for e in entries}),
        "recordings": sorted({e["recording_id"] for e in entries}),
    }


def _glob_shards(directory: Path) -> list[Path]:
    # *.h5 never matches a writer's '<name>.h5.partial', so unfinished shards are skipped.
    return sorted(p for p in directory.rglob("*.h5") if p.is_file() and not p.name.endswith(PARTIAL_SUFFIX))


def write_manifest(directory: str | os.PathLike, *, sha256: bool = False) -> Path:
    """Scan ``directory`` (recursively) for shards and write ``directory/manifest.json`` atomically."""
    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, "not a directory")
    paths = _glob_shards(d)
    if not paths:
        raise ShardError(d, "no shards (*.h5) found")
    out = d / MANIFEST_NAME
    write_json(out, build_manifest(paths, root=d, sha256=sha256))
    return out


def read_manifest(path: str | os.PathLike) -> list[Path]:
    """Shard paths listed in a manifest file, resolved against its folder."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, f"cannot read manifest ({type(e).__name__}: {e})") from None
    if not isinstance(doc, dict) or doc.get("schema") != MANIFEST_SCHEMA:
        raise InputError(path, f"not a shard manifest (schema is not {MANIFEST_SCHEMA!r})")
    if int(doc.get("schema_version", 0)) > MANIFEST_VERSION:
        raise InputError(path, f"manifest schema_version {doc.get('schema_version')} is newer than "
                               f"this tool ({MANIFEST_VERSION})")
    out = []
    for e in doc.get("shards", []):
        p = Path(e["file"])
        p = p if p.is_absolute() else path.parent / p
        if not p.exists():
            raise ShardError(p, f"listed in {path} but missing (rebuild it: glovelabel manifest {path.parent})")
        out.append(p)
    return out


def expand_shard_paths(paths_or_dirs: Iterable[str | os.PathLike]) -> list[Path]:
    """Shard file paths from files, directories and manifest files; sorted, duplicates removed.

    A directory yields every ``*.h5`` beneath it (a stale manifest can then never hide a
    shard); a ``*.json`` manifest yields exactly the shards it lists, so a fixed dataset is
    named by its manifest file. Raises :class:`ShardError` if nothing is found.
    """
    found: dict[Path, Path] = {}
    args = [Path(p) for p in paths_or_dirs]
    for p in args:
        if p.is_dir():
            items = _glob_shards(p)
            if not items:
                raise ShardError(p, "no shards (*.h5) found in this directory")
        elif p.suffix == ".json":
            items = read_manifest(p)
        elif p.exists():
            items = [p]
        else:
            raise ShardError(p, "no such shard, directory or manifest")
        for q in items:
            found.setdefault(q.resolve(), q)
    if not found:
        raise ShardError(None, "no shards given")
    return sorted(found.values(), key=lambda q: str(q))


def load_shards(paths_or_dirs: Iterable[str | os.PathLike] | str | os.PathLike, mode: str = "r") -> list[Shard]:
    """Open every shard named by ``paths_or_dirs`` (see :func:`expand_shard_paths`)."""
    if isinstance(paths_or_dirs, (str, os.PathLike)):
        paths_or_dirs = [paths_or_dirs]
    return [open_shard(p, mode) for p in expand_shard_paths(paths_or_dirs)]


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
    }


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
