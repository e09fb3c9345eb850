"""The recording ingest reads: opening it with the options' overrides, and its SHA-256."""

from __future__ import annotations

import hashlib
import os
import threading
from concurrent.futures import CancelledError, ThreadPoolExecutor
from pathlib import Path

from glovelabel.errors import ConfigError, RecordingError
from glovelabel.ingest.options import IngestOptions
from glovelabel.readers import Recording, open_recording


def open_recording_for(path: str | os.PathLike, opts: IngestOptions) -> Recording:
    """Open ``path`` with the readers of ``glovelabel.readers`` and the intrinsics/depth overrides."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(p, "no such file or directory")
    if p.is_file() and p.stat().st_size == 0:
        raise RecordingError(p, "empty file, not a recording")
    rec = open_recording(p, intrinsics=opts.intrinsics, depth_scale=opts.depth_scale,
                         intrinsics_file=opts.intrinsics_file, min_confidence=opts.min_confidence,
                         color_topic=opts.color_topic, depth_topic=opts.depth_topic)
    try:
        check_overrides_apply(p, opts, rec.source_info)
    except BaseException:
        rec.close()
        raise
    return rec


def check_overrides_apply(path: Path, opts: IngestOptions, info: dict) -> None:
    """ConfigError when ``--intrinsics``, ``--intrinsics-file`` or ``--depth-scale`` was given but
    the recording's own metadata (or a sidecar file) won, so the option would be ignored while the
    shards' params record it as used."""
    src = str(info.get("intrinsics_source", ""))
    if opts.intrinsics is not None and src != "argument":
        raise ConfigError(f"--intrinsics cannot apply to {path}: its intrinsics come from {src or 'the recording'}; "
                          "leave the option out")
    if opts.intrinsics_file is not None and not src.startswith("sidecar"):
        raise ConfigError(f"--intrinsics-file cannot apply to {path}: its intrinsics come from "
                          f"{src or 'the recording'}; leave the option out")
    if opts.depth_scale is not None:
        dsrc = info.get("depth_unit_source", info.get("depth_scale_source"))
        if dsrc != "argument":
            raise ConfigError(f"--depth-scale cannot apply to {path}: its depth unit comes from "
                              f"{dsrc or 'the recording format'}; leave the option out")


def source_sha256(path: str | os.PathLike, cancel: threading.Event | None = None) -> str:
    """SHA-256 of a recording file, or of a frame folder (relative names + contents, sorted).
    ``cancel``: when set, hashing stops within a block and raises ``CancelledError``."""
    p = Path(path)
    h = hashlib.sha256()
    files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file())
    for q in files:
        if q is not p:
            h.update(str(q.relative_to(p)).encode() + b"\0")
        with open(q, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                if cancel is not None and cancel.is_set():
                    raise CancelledError
                h.update(block)
    return h.hexdigest()


class SourceHash:
    """The source's SHA-256, computed on a thread from when the context is entered.

    It takes seconds for a multi-GB recording (hashlib releases the GIL), so it runs while the
    colour model is built and, on a fresh run, while the first shards are written.
    :meth:`result` waits for it (and re-raises a failure in the caller's thread). Leaving the
    context before that stops the hashing, so an error elsewhere (a bad rectangle, say) is
    reported at once and the process does not wait for the hash to exit.
    """

    def __init__(self, path: Path):
        self._path = path
        self._cancel = threading.Event()
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="ingest-sha256")
        self._future = None
        #: the digest once :meth:`result` has returned it, else None
        self.known: str | None = None

    def __enter__(self) -> "SourceHash":
        self._future = self._pool.submit(source_sha256, self._path, self._cancel)
        return self

    def result(self) -> str:
        """The hex digest (waits for it)."""
        self.known = self._future.result()
        return self.known

    def __exit__(self, *exc) -> None:
        self._cancel.set()  # no effect once the hash is done
        self._pool.shutdown(wait=False)
