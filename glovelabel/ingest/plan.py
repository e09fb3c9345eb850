"""Where a run starts, from what is on disk: segments, kept shards, a completed earlier run.

Segments: the selected source frames ``range(start, end, every)`` are cut into segments of
``shard_frames`` *selected positions*; segment ``s`` covers source indices
``[start + s*shard_frames*every, start + (s+1)*shard_frames*every)``. The cut depends only on
source indices, so a rerun after a kill reproduces the same shards and resumes from the first
missing one. Planning only reads (shard metadata, the run record); it writes nothing.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from glovelabel.errors import InputError, ShardError
from glovelabel.ingest.options import IngestOptions
from glovelabel.shards import ShardMeta, open_shard
from glovelabel.shards.schema import run_record_path  # noqa: F401  (where ingest keeps its run record)


@dataclass(frozen=True)
class Segments:
    """The cut of ``range(start, end, every)`` into shards of ``shard_frames`` selected frames;
    ``end`` is already clipped to the recording's length where that is known (None: to the end)."""

    start: int
    end: int | None
    every: int
    shard_frames: int

    @classmethod
    def of(cls, opts: IngestOptions, n_frames: int | None) -> "Segments":
        """The segments of ``opts``'s selection in a recording of ``n_frames`` (None: unknown)."""
        end = opts.end
        if n_frames is not None:
            end = n_frames if end is None else min(end, n_frames)
        return cls(opts.start, end, opts.every, opts.shard_frames)

    @property
    def source_frames(self) -> int:
        """Source frames per segment."""
        return self.shard_frames * self.every

    def index_of(self, source_index: int) -> int:
        """The segment a source frame belongs to."""
        return (source_index - self.start) // self.source_frames

    def first_source(self, s: int) -> int:
        """The first source index of segment ``s``."""
        return self.start + s * self.source_frames

    def source_range(self, s: int) -> tuple[int, int | None]:
        """``[lo, hi)`` source indices of segment ``s`` (hi None: to the end of an unknown length)."""
        lo = self.first_source(s)
        hi = lo + self.source_frames if self.end is None else min(lo + self.source_frames, self.end)
        return lo, hi

    def n_selected_from(self, s: int) -> int | None:
        """Selected frames from segment ``s`` on (None where the length is unknown)."""
        if self.end is None:
            return None
        return max(0, len(range(self.first_source(s), self.end, self.every)))


@dataclass(frozen=True)
class ResumePlan:
    """What an ingest run keeps and where it starts writing."""

    existing: dict[int, Path]  #: shards of this recording id in the folder, by segment (any run)
    keep: dict[int, Path]  #: complete shards of this source and parameters, kept as they are
    first_segment: int  #: the first segment to write: 0..first_segment-1 are all kept
    complete_frames: int | None  #: a completed earlier run with exactly these shards: its frames

    @property
    def already_complete(self) -> bool:
        """Whether an earlier run already wrote everything (nothing to do)."""
        return self.complete_frames is not None

    @property
    def kept_shards(self) -> tuple[Path, ...]:
        """The kept shards before :attr:`first_segment`, in order."""
        return tuple(self.keep[s] for s in range(self.first_segment))


def plan_resume(out_dir: Path, rid: str, sparams: dict, source_hash: Callable[[], str], force: bool) -> ResumePlan:
    """The plan for ingesting recording ``rid`` into ``out_dir`` with shard parameters ``sparams``.

    ``source_hash()`` gives the source's SHA-256; it is asked for only when there is something
    on disk to compare it with (a fresh run does not wait for it). A readable shard of another
    source or other parameters raises InputError unless ``force``; an unreadable one is redone.
    With ``force`` nothing is kept; nothing is deleted up front either: shards are replaced one
    by one (atomic rename) and leftovers of an older, longer run are removed only after the
    run succeeded.
    """
    existing = existing_shards(out_dir, rid) if out_dir.is_dir() else {}
    record_p = run_record_path(out_dir, rid)
    if existing or record_p.is_file():
        source_hash()  # needed now, to tell a resume from another source
    keep: dict[int, Path] = {}
    for s, p in sorted(existing.items()):
        meta = _readable_meta(p)
        if meta is None:
            continue  # unreadable: it is redone (and replaced)
        if meta.source_sha256 != source_hash() or meta.params != sparams:
            if not force:
                what = "another source file" if meta.source_sha256 != source_hash() else "other parameters"
                raise InputError(p, f"existing shard was made from {what}; pass --force to overwrite, "
                                    "or choose another -o DIR")
            continue
        keep[s] = p
    if force:
        keep = {}
    s0 = 0
    while s0 in keep:
        s0 += 1
    complete = None if force else _completed_run(record_p, source_hash, sparams, s0)
    return ResumePlan(existing, keep, s0, complete)


def _readable_meta(p: Path) -> ShardMeta | None:
    try:
        with open_shard(p) as sh:
            return sh.meta
    except ShardError:
        return None


def _completed_run(record_p: Path, source_hash: Callable[[], str], sparams: dict, n_shards: int) -> int | None:
    """The frames of the run the run record describes, if it completed with this source, these
    parameters and exactly ``n_shards`` shards; else None."""
    if not record_p.is_file():
        return None
    try:
        rec_prev = json.loads(record_p.read_text())
    except (OSError, ValueError):
        rec_prev = {}
    n_prev = int(rec_prev.get("n_shards", -1))
    if (rec_prev.get("complete") and rec_prev.get("source_sha256") == source_hash()
            and rec_prev.get("params") == sparams and n_prev == n_shards):
        return int(rec_prev.get("n_frames", 0))
    return None


def existing_shards(out_dir: Path, rid: str) -> dict[int, Path]:
    """The shards ``<rid>-NNNNN.h5`` in ``out_dir``, by segment index."""
    pat = re.compile(re.escape(rid) + r"-(\d{5,})\.h5$")
    out = {}
    for p in out_dir.glob(f"{rid}-*.h5"):
        m = pat.match(p.name)
        if m:
            out[int(m.group(1))] = p
    return out


def model_path_for(out_dir: Path, rid: str) -> Path:
    """Where ingest saves the colour model it used: ``DIR/<rec>.colour.json``."""
    return out_dir / f"{rid}.colour.json"
