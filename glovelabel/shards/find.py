"""Finding shards: the one way every command turns its arguments into shard files.

An argument is a shard file (taken as given), a folder (every ``*.h5`` beneath it, searched
recursively; a killed writer's ``*.h5.partial`` never matches, and a stale manifest can never
hide a shard) or a ``*.json`` manifest (exactly the shards it lists: the way to name a fixed
dataset). ``glovelabel info|export`` and ``hpe-train seg train|eval --data`` take these.
Every lookup also checks that the shards form a complete set (:mod:`.complete`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable, Iterable

from glovelabel.errors import InputError, ShardError
from glovelabel.shards.complete import incomplete_error, set_problems
from glovelabel.shards.reader import Shard, open_shard
from glovelabel.shards.schema import MANIFEST_SCHEMA, MANIFEST_VERSION, PARTIAL_SUFFIX


def shards_in_folder(directory: str | os.PathLike) -> list[Path]:
    """Every ``*.h5`` file beneath ``directory`` (recursively), sorted by path; no ``*.partial``."""
    # *.h5 never matches a writer's '<name>.h5.partial', so unfinished shards are skipped.
    return sorted(p for p in Path(directory).rglob("*.h5") if p.is_file() and not p.name.endswith(PARTIAL_SUFFIX))


def read_manifest(path: str | os.PathLike) -> list[Path]:
    """Shard paths listed in a manifest file, in its order, resolved against its folder.

    InputError if the file is not a readable manifest of a known version; ShardError naming
    the first listed shard that is missing."""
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


def _shards_named_by(p: Path) -> list[Path]:
    if p.is_dir():
        items = shards_in_folder(p)
        if not items:
            raise ShardError(p, "no shards found (no *.h5 shards in this folder or below)")
        return items
    if p.suffix == ".json":
        return read_manifest(p)
    if p.exists():
        return [p]
    raise ShardError(p, "no such shard, directory or manifest")


def find_shards(paths: Iterable[str | os.PathLike], *, allow_incomplete: bool = False,
                on_incomplete: Callable[[list[str]], None] | None = None) -> list[Path]:
    """Shard files named by ``paths`` (files, folders, manifest files; see the module), in the
    order given (a folder's shards sorted by path, a manifest's in its order), each file once
    (the first time it is named).

    Raises :class:`ShardError` naming a path that is missing or a folder without shards, or
    when no shard is named at all; a bad manifest raises :class:`InputError`. When the shards
    are not a complete set (:func:`glovelabel.shards.complete.set_problems`: an unfinished
    ingest, a partial file, a live writer, pins that disagree) it raises
    :class:`~glovelabel.shards.complete.IncompleteSetError`, unless ``allow_incomplete``: then
    ``on_incomplete(problems)`` is told and the shards found are returned.
    """
    paths = list(map(Path, paths))
    found: dict[Path, Path] = {}
    for p in paths:
        for q in _shards_named_by(p):
            found.setdefault(q.resolve(), q)
    if not found:
        raise ShardError(None, "no shards given")
    problems = set_problems(paths, found.values())
    if problems:
        if not allow_incomplete:
            raise incomplete_error(problems)
        if on_incomplete is not None:
            on_incomplete(problems)
    return list(found.values())


def expand_shard_paths(paths_or_dirs: Iterable[str | os.PathLike], **kw) -> list[Path]:
    """:func:`find_shards` (same keywords), sorted by path."""
    return sorted(find_shards(paths_or_dirs, **kw), key=lambda q: str(q))


def load_shards(paths_or_dirs: Iterable[str | os.PathLike] | str | os.PathLike, mode: str = "r",
                **kw) -> list[Shard]:
    """Open every shard named by ``paths_or_dirs`` (one path or several; see
    :func:`expand_shard_paths`, whose keywords it takes)."""
    if isinstance(paths_or_dirs, (str, os.PathLike)):
        paths_or_dirs = [paths_or_dirs]
    return [open_shard(p, mode) for p in expand_shard_paths(paths_or_dirs, **kw)]
