"""Completion of a set of shards: whether what :func:`glovelabel.shards.find.find_shards` found
is a finished dataset or part of one.

A shard file is whole on its own (``complete = 1``, checksums); a *set* is complete when
nothing it belongs to is unfinished:

* shards that ingest wrote (their ``params`` carry the ingest schema) need their run record
  ``<rec>.ingest.json`` beside them saying ``complete: true``, listing each of them with a pin
  (:func:`glovelabel.shards.integrity.shard_pin`) that still matches, every listed shard present;
* no ``<rec>-NNNNN.h5.partial`` (a shard being written, or a killed writer's) beside them;
* the folder's lock file is not held by a live writer;
* a manifest must say ``complete: true`` and its pins must match the shards it lists.

Shards written directly with :class:`ShardWriter` (tests, tools) have no run record and are
complete by their own marker. Review edits change labels and statuses, which no pin covers;
a re-seeded colour model changes a shard's metadata digest, so the reviewer's rewrite calls
:func:`repin` to carry the pins that matched the old shard over to the new one: a reviewed set
stays complete, a shard damaged before the review still shows.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import h5py

from glovelabel.errors import ShardError
from glovelabel.lockfile import read_holder
from glovelabel.shards.integrity import pin_problems, shard_pin
from glovelabel.shards.schema import (
    INGEST_PARAMS_SCHEMA,
    LOCK_NAME,
    MANIFEST_NAME,
    MANIFEST_SCHEMA,
    PARTIAL_SUFFIX,
    RUN_RECORD_SUFFIX,
    attr_str,
    run_record_path,
)


class IncompleteSetError(ShardError):
    """The shards named form an unfinished or damaged set (the message says what is wrong)."""


@dataclass(frozen=True)
class _Group:
    folder: Path
    rid: str


def _shard_identity(p: Path) -> tuple[str, bool] | None:
    """(recording id, written by ingest) of shard ``p``; None when it cannot be read (the
    reader or validator reports that file itself)."""
    try:
        with h5py.File(p, "r") as f:
            rid = attr_str(f.attrs["recording_id"])
            params = json.loads(attr_str(f.attrs.get("params", "{}")))
    except (OSError, KeyError, ValueError, TypeError):
        return None
    return rid, isinstance(params, dict) and params.get("schema") == INGEST_PARAMS_SCHEMA


def _read_json(p: Path) -> dict | None:
    try:
        doc = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def lock_holder(folder: Path) -> str | None:
    """A description of the live writer holding ``folder``'s lock file, or None."""
    lock = folder / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = read_holder(lock)
        if holder is not None and holder.pid == os.getpid() and holder.host == socket.gethostname():
            return None  # this process is the writer (ingest writing its manifest)
        return holder.describe() if holder else "another process"
    finally:
        os.close(fd)  # closing drops a lock taken here
    return None


def _record_problems(group: _Group, found: set[Path], ingest_made: bool) -> list[str]:
    """Problems of one recording's shards in one folder against its run record."""
    rec_p = run_record_path(group.folder, group.rid)
    if not rec_p.is_file():
        if ingest_made:
            return [f"{rec_p}: missing: the ingest of {group.rid!r} did not finish (run the same ingest "
                    "command again to complete it)"]
        return []
    rec = _read_json(rec_p)
    if rec is None:
        return [f"{rec_p}: not a readable run record"]
    if rec.get("complete") is not True:
        return [f"{rec_p}: the ingest of {group.rid!r} has not finished (still running, or killed: run the "
                "same ingest command again to complete it)"]
    problems, listed = [], set()
    for e in rec.get("shards", []):
        name, pin = (e, {}) if isinstance(e, str) else (e.get("file", ""), e)
        p = group.folder / name
        listed.add(p.resolve())
        if not p.is_file():
            problems.append(f"{p}: listed in {rec_p.name} but missing")
        elif pin:
            problems += [f"{p}: {q}" for q in pin_problems(shard_pin(p), pin, f"the run record {rec_p.name}")]
    problems += [f"{p}: not in the run record {rec_p.name} (left by another run?)" for p in sorted(found)
                 if p.resolve() not in listed]
    return problems


def _manifest_problems(path: Path) -> list[str]:
    """A manifest's own completeness flag and its pins against the shards it lists."""
    doc = _read_json(path)
    if doc is None or doc.get("schema") != MANIFEST_SCHEMA:
        return []  # read_manifest reports an unreadable manifest
    if "complete" not in doc:
        return [f"{path}: written by an older version that did not record completeness; rebuild it "
                f"(glovelabel manifest {path.parent})"]
    problems = []
    if doc["complete"] is not True:
        why = "; ".join(doc.get("incomplete", [])[:1])
        problems.append(f"{path}: lists an incomplete set{f' ({why})' if why else ''}")
    for e in doc.get("shards", []):
        p = Path(e.get("file", ""))
        p = p if p.is_absolute() else path.parent / p
        if p.is_file() and "meta_sha256" in e:
            problems += [f"{p}: {q}" for q in pin_problems(shard_pin(p), e, f"the manifest {path.name}")]
    return problems


def _folder_extras(folder: Path) -> tuple[list[str], set[_Group]]:
    """Problems of a folder argument beyond its shards (a live writer's lock, partial files) and
    the recordings its run records and partial files name (whose shards may all be missing)."""
    problems, groups = [], set()
    holder = lock_holder(folder)
    if holder:
        problems.append(f"{folder}: being written by {holder}")
    for lock in folder.rglob(LOCK_NAME):
        if lock.parent != folder and (h := lock_holder(lock.parent)):
            problems.append(f"{lock.parent}: being written by {h}")
    for rec in folder.rglob(f"*{RUN_RECORD_SUFFIX}"):
        groups.add(_Group(rec.parent.resolve(), rec.name[:-len(RUN_RECORD_SUFFIX)]))
    for part in sorted(folder.rglob(f"*.h5{PARTIAL_SUFFIX}")):
        problems.append(f"{part}: a shard still being written, or left by a killed writer")
    return problems, groups


def set_problems(args: Iterable[str | os.PathLike], shards: Iterable[Path], finishing: Iterable[str] = (),
                 manifests: bool = True) -> list[str]:
    """Why the set of ``shards`` found from ``args`` (files, folders, manifests) is not a
    complete dataset, one ``"path: what"`` line each ([] = complete). ``finishing``: recording
    ids whose run record the caller is about to complete (ingest writing its manifest);
    ``manifests=False``: a folder's manifest.json is not checked (it is being rebuilt)."""
    problems: list[str] = []
    groups: dict[_Group, tuple[set[Path], bool]] = {}
    for a in map(Path, args):
        if a.is_dir():
            extra, named = _folder_extras(a)
            problems += extra
            for g in named:
                groups.setdefault(g, (set(), False))
            if manifests and (a / "manifest.json").is_file():
                problems += _manifest_problems(a / "manifest.json")
        elif a.suffix == ".json":
            problems += _manifest_problems(a)
    for p in shards:
        ident = _shard_identity(p)
        if ident is None:
            continue
        g = _Group(p.parent.resolve(), ident[0])
        found, made = groups.get(g, (set(), False))
        found.add(p)
        groups[g] = (found, made or ident[1])
        partials = sorted(p.parent.glob(f"{ident[0]}-*.h5{PARTIAL_SUFFIX}"))
        problems += [f"{q}: a shard still being written, or left by a killed writer" for q in partials]
    skip = set(finishing)
    for g, (found, made) in sorted(groups.items(), key=lambda kv: (str(kv[0].folder), kv[0].rid)):
        if g.rid not in skip:
            problems += _record_problems(g, found, made)
    return list(dict.fromkeys(problems))  # each once, first mention first


def incomplete_error(problems: list[str]) -> IncompleteSetError:
    """The one-line refusal of an incomplete set: its first problem and how many more."""
    more = f" (and {len(problems) - 1} more problem(s); glovelabel validate lists them)" if len(problems) > 1 else ""
    return IncompleteSetError(None, f"incomplete shard set: {problems[0]}{more}; pass --allow-incomplete to "
                                    "use it anyway")


def repin(shard: Path, old_pin: dict, new_pin: dict, levels: int = 4) -> list[Path]:
    """After a legitimate rewrite of ``shard`` (the reviewer's), replace its pins that equal
    ``old_pin`` with ``new_pin`` in its run record and in the manifests of its folder and up to
    ``levels - 1`` folders above; returns the files rewritten (atomically). A pin that did not
    match the old shard is left as it is, so damage from before the rewrite keeps showing."""
    from glovelabel.atomic import write_json

    shard = Path(shard).resolve()
    rid, _ = _shard_identity(shard) or ("", False)
    docs = [run_record_path(shard.parent, rid)] if rid else []
    docs += [d / MANIFEST_NAME for d in [shard.parent, *shard.parents][:levels]]
    changed = []
    for doc_p in docs:
        doc = _read_json(doc_p) if doc_p.is_file() else None
        if not isinstance(doc, dict):
            continue
        hit = False
        for e in doc.get("shards", []):
            if isinstance(e, dict) and _names(doc_p.parent, e.get("file", ""), shard) \
                    and not pin_problems(old_pin, e, ""):
                e.update({k: v for k, v in new_pin.items() if k in e})
                hit = True
        if hit:
            write_json(doc_p, doc)
            changed.append(doc_p)
    return changed


def _names(folder: Path, name: str, shard: Path) -> bool:
    p = Path(name)
    return bool(name) and (p if p.is_absolute() else folder / p).resolve() == shard
