"""The review journal: an fsync'd append-only log per shard, ``<shard>.review.jsonl``.

Every verdict and every finished stroke is one JSON line, written with one ``write`` on an
``O_APPEND`` descriptor and made durable with ``fsync`` before the reviewer moves on, so a
``kill -9`` loses at most the stroke still being drawn. Records hold absolute states (this
frame's labels are now X, its status Y), never deltas, so replaying a journal over a shard
that already holds some of it (a merge that renamed the new shard but died before removing the
journal) gives the same result.

Lines: the first is a header naming the shard (``op = "journal"``); then ``op`` is
``"labels"`` (frame ``i``, label map as zlib + base64 of the HxW uint8 bytes, ``status``, ``auto``:
an automatic re-label), ``"status"`` (frame ``i``, ``status``, ``reason`` digit) or ``"cursor"``
(frame ``i`` the reviewer was on) or ``"colour_model"`` (a re-seeded model). A last line cut short by a kill (no newline, or not JSON) is
the stroke in progress: it is dropped and cut off the file before appending resumes; a bad line
anywhere else is corruption and raises :class:`JournalError`.
"""

from __future__ import annotations

import base64
import json
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from glovelabel.errors import ShardError

JOURNAL_SCHEMA = "glovelabel.review.journal"
JOURNAL_VERSION = 1
JOURNAL_SUFFIX = ".review.jsonl"


class JournalError(ShardError):
    """A review journal that cannot be read or does not belong to its shard."""


def journal_path(shard_path: str | os.PathLike) -> Path:
    """``<shard>.review.jsonl`` beside the shard."""
    p = Path(shard_path)
    return p.with_name(p.name + JOURNAL_SUFFIX)


def encode_labels(labels: np.ndarray) -> str:
    """An HxW uint8 label map as zlib (level 1) + base64 text (a few kB for 640x480)."""
    return base64.b64encode(zlib.compress(np.ascontiguousarray(labels, np.uint8).data, 1)).decode("ascii")


def decode_labels(text: str, shape: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`encode_labels`; ValueError when it is not ``shape`` pixels."""
    raw = zlib.decompress(base64.b64decode(text))
    if len(raw) != shape[0] * shape[1]:
        raise ValueError(f"label map of {len(raw)} bytes, expected {shape[0]}x{shape[1]}")
    return np.frombuffer(raw, np.uint8).reshape(shape).copy()


@dataclass
class Replay:
    """The state a journal holds, by frame index: ``labels`` (HxW uint8), ``status`` codes,
    ``reason`` digits, ``auto`` (frames whose labels are an automatic re-label), ``cursor``
    (the last frame the reviewer was on, or None) and ``n_records`` (records read)."""

    labels: dict[int, np.ndarray] = field(default_factory=dict)
    status: dict[int, int] = field(default_factory=dict)
    reason: dict[int, int] = field(default_factory=dict)
    auto: set[int] = field(default_factory=set)
    cursor: int | None = None
    cursor_time: float = 0.0  #: when the reviewer was there (Unix seconds)
    colour_model: dict | None = None  #: a re-seeded colour model (the shard's metadata on merge)
    n_records: int = 0
    dropped_tail: bool = False  #: the last line was cut short (a stroke lost in a kill)


class Journal:
    """The journal of one shard: ``identity`` is the header's shard description (recording,
    segment, frames, size) that a journal must match to be replayed onto that shard."""

    def __init__(self, path: str | os.PathLike, identity: dict, shape: tuple[int, int], fsync: bool = True):
        self.path = Path(path)
        self.identity = dict(identity)
        self.shape = shape
        self.fsync = fsync
        self._fd: int | None = None

    # -- reading ------------------------------------------------------------------------------
    def replay(self) -> Replay:
        """Read the journal (an absent one is empty) and cut off a torn last line."""
        out = Replay()
        if not self.path.exists():
            return out
        data = self.path.read_bytes()
        lines = data.split(b"\n")
        good_end = 0
        for k, line in enumerate(lines):
            last = k == len(lines) - 1
            if not line:
                continue
            try:
                rec = json.loads(line)
                if last:
                    raise ValueError("no newline: cut short")
                self._apply(rec, out, first=good_end == 0)
            except (ValueError, KeyError, TypeError) as e:
                if last:
                    out.dropped_tail = True
                    break
                raise JournalError(self.path, f"line {k + 1} is corrupt ({e}); move the file away to "
                                              f"open the shard without it") from None
            good_end += len(line) + 1
        if good_end < len(data):
            os.truncate(self.path, good_end)
        return out

    def _apply(self, rec: dict, out: Replay, first: bool) -> None:
        op = rec["op"]
        if first or op == "journal":
            if op != "journal" or rec.get("schema") != JOURNAL_SCHEMA:
                raise ValueError("no journal header")
            if int(rec.get("version", 0)) > JOURNAL_VERSION:
                raise JournalError(self.path, f"journal version {rec['version']} is newer than this tool")
            theirs = {k: rec.get(k) for k in self.identity}
            if theirs != self.identity:
                raise JournalError(self.path, f"journal belongs to another shard ({theirs} != {self.identity}); "
                                              f"move it away")
            return
        out.n_records += 1
        if op == "colour_model":
            out.colour_model = dict(rec["model"])
            return
        i = int(rec["i"])
        if op == "labels":
            out.labels[i] = decode_labels(rec["labels"], self.shape)
            out.status[i] = int(rec["status"])
            (out.auto.add if rec.get("auto") else out.auto.discard)(i)
        elif op == "status":
            out.status[i] = int(rec["status"])
            out.reason[i] = int(rec.get("reason", 0))
        elif op == "cursor":
            out.cursor, out.cursor_time = i, float(rec.get("t", 0.0))
        else:
            raise ValueError(f"unknown op {op!r}")

    # -- writing ------------------------------------------------------------------------------
    def _open(self) -> int:
        if self._fd is None:
            new = not self.path.exists() or self.path.stat().st_size == 0
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            if new:
                head = {"op": "journal", "schema": JOURNAL_SCHEMA, "version": JOURNAL_VERSION, **self.identity}
                self._write([head], durable=True)
        return self._fd

    def _write(self, records: list[dict], durable: bool) -> None:
        data = b"".join(json.dumps(r, separators=(",", ":")).encode() + b"\n" for r in records)
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        if durable and self.fsync:
            os.fsync(self._fd)

    def append(self, records: list[dict], durable: bool = True) -> None:
        """Append records (dicts made by :func:`labels_record` etc.) in one write; fsync unless
        ``durable`` is False (cursor moves: losing one only costs where the reviewer was)."""
        self._open()
        self._write(records, durable)

    def remove(self) -> None:
        """Delete the journal (after its content was merged into the shard)."""
        self.close()
        self.path.unlink(missing_ok=True)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def labels_record(i: int, labels: np.ndarray, status: int, auto: bool = False) -> dict:
    return {"op": "labels", "i": int(i), "status": int(status), "auto": bool(auto), "labels": encode_labels(labels)}


def status_record(i: int, status: int, reason: int = 0) -> dict:
    return {"op": "status", "i": int(i), "status": int(status), "reason": int(reason)}


def cursor_record(i: int) -> dict:
    return {"op": "cursor", "i": int(i)}


def colour_model_record(model: dict) -> dict:
    return {"op": "colour_model", "model": model}
