"""The segment writer: labelled frames -> one shard per segment, then the run record.

Shards roll over when a frame of a new segment arrives; a finished shard's fsync and rename
run on their own thread while the next one is written, and all are awaited before the run
counts as done. On any exception the shard being written is discarded (no file that looks
complete) and the shards finished before it stay valid. Only after the whole run succeeded
are leftovers of an older, longer run removed and the run record + manifest written.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterator

from glovelabel import __version__
from glovelabel.atomic import write_json
from glovelabel.camera import Intrinsics
from glovelabel.colour import ColourModel
from glovelabel.errors import InputError, RecordingError, os_error_reason
from glovelabel.ingest.options import IngestOptions, IngestResult
from glovelabel.ingest.plan import ResumePlan, Segments, model_path_for, run_record_path
from glovelabel.ingest.source import SourceHash
from glovelabel.lockfile import OutputLock
from glovelabel.shards import ShardMeta, ShardWriter, open_shard, shard_name
from glovelabel.shards.integrity import shard_pin
from glovelabel.shards.schema import LOCK_NAME, RUN_RECORD_SCHEMA


@contextlib.contextmanager
def locked_output(out_dir: Path, purpose: str) -> Iterator[bool]:
    """Create ``out_dir`` if needed and hold its lock file (one writer per folder: a second
    ingest into it is refused, naming the first) for the ``with`` body; yields whether the
    folder was created here. A folder created here and left empty is removed on the way out,
    so a failed first run leaves nothing behind."""
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        # mkdir(parents=True) says "exists" of a parent that is a file
        why = "a part of the path is a file, not a directory" if isinstance(e, FileExistsError) else os_error_reason(e)
        raise InputError(out_dir, f"cannot create the output folder ({why})") from None
    try:
        with OutputLock(out_dir / LOCK_NAME, purpose):
            yield created
    finally:
        if created:
            with contextlib.suppress(OSError):
                out_dir.rmdir()  # only if empty


class ShardSink:
    """Appends encoded frames to the shard of their segment, opening the next shard as frames
    of a new segment arrive. ``new_meta(segment, height, width)`` gives a shard's metadata;
    ``source_hash()`` the source's SHA-256, stored in each shard when it is finished (so the
    frames need not wait for the hash). :attr:`written` lists the shards finished so far."""

    def __init__(self, out_dir: Path, rid: str, opts: IngestOptions, new_meta: Callable[[int, int, int], ShardMeta],
                 source_hash: Callable[[], str]):
        self.out_dir, self.rid, self.opts = out_dir, rid, opts
        self._new_meta, self._source_hash = new_meta, source_hash
        self.written: list[Path] = []
        self._stack = ExitStack()
        self._writer: ShardWriter | None = None
        self._segment: int | None = None
        self._commit_pool = ThreadPoolExecutor(1, thread_name_prefix="ingest-commit")
        self._commits: list = []

    def append(self, segment: int, height: int, width: int, encoded) -> None:
        """Append one encoded frame of ``segment`` (frames come in source order)."""
        if segment != self._segment:
            if self._writer is not None:
                self._commit_async()
            self._open(segment, height, width)
        self._writer.append_encoded(encoded)

    def close(self) -> None:
        """Finish the last shard and wait for every commit (the run's shards are then complete)."""
        if self._writer is not None:
            self._writer.update_meta(source_sha256=self._source_hash())
            self._stack.close()
            self.written.append(self._writer.path)
            self._writer = None
        for c in self._commits:
            c.result()

    def discard(self, exc_info) -> None:
        """After an error: the shard being written is discarded; those finished before it are
        committed (waited for) and stay complete."""
        self._stack.__exit__(*exc_info)
        self._commit_pool.shutdown(wait=True)

    def shutdown(self) -> None:
        """Wait for the commit thread (idempotent)."""
        self._commit_pool.shutdown(wait=True)

    def _open(self, segment: int, height: int, width: int) -> None:
        self._stack = ExitStack()
        self._writer = self._stack.enter_context(ShardWriter(
            self.out_dir / shard_name(self.rid, segment), self._new_meta(segment, height, width),
            color_format=self.opts.color_format, compression=self.opts.compression, overwrite=True))
        self._segment = segment

    def _commit_async(self) -> None:
        # the fsync and rename run on the commit thread while the next shard is written, so they
        # do not stall the pipeline (docs/adr/0010-ingest-throughput.md)
        self._writer.update_meta(source_sha256=self._source_hash())
        self._stack.pop_all()  # the writer's exit is the commit
        self._commits.append(self._writer.close_async(self._commit_pool))
        self.written.append(self._writer.path)


class RunWriter:
    """The output side of one ingest run into ``out_dir`` (created here if missing) for the
    plan ``plan``: shards of the segments from ``plan.first_segment`` on, then the run record."""

    def __init__(self, out_dir: Path, rid: str, source: Path, opts: IngestOptions, model: ColourModel,
                 sparams: dict, intrinsics: Intrinsics, segments: Segments, plan: ResumePlan,
                 source_hash: SourceHash):
        self.out_dir, self.rid, self.source, self.opts = out_dir, rid, source, opts
        self.model, self.sparams, self.intrinsics, self.segments = model, sparams, intrinsics, segments
        self.plan, self.source_hash = plan, source_hash
        out_dir.mkdir(parents=True, exist_ok=True)
        self.written: list[Path] = list(plan.kept_shards)
        self.n_kept = 0
        for p in plan.kept_shards:
            with open_shard(p) as sh:
                self.n_kept += len(sh)
        self._record_started()

    def _record_started(self) -> None:
        """The run record says ``complete: false`` before any shard is written, so a run that
        is killed or fails leaves a folder every reader of shards sees as unfinished."""
        write_json(run_record_path(self.out_dir, self.rid), {
            "schema": RUN_RECORD_SCHEMA, "complete": False, "tool_version": __version__,
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds"), "pid": os.getpid(),
            "host": socket.gethostname(), "recording_id": self.rid, "source_file": str(self.source),
            "params": self.sparams, "shards": [p.name for p in self.written]})

    def shard_meta(self, s: int, h: int, w: int) -> ShardMeta:
        """The metadata of segment ``s``'s shard of ``w`` x ``h`` pixel frames (the hash is set when
        the shard is finished, unless it is known already)."""
        it = self.intrinsics
        if (it.width, it.height) != (w, h):
            it = it.resized(w, h)
        params = self.opts.label
        return ShardMeta(recording_id=self.rid, subject_id=self.opts.subject_id, source_file=self.source.name,
                         source_sha256=self.source_hash.known or "", intrinsics=it,
                         depth_unit_m=self.opts.depth_unit_m, depth_range_m=(params.depth_min_m, params.depth_max_m),
                         colour_model=self.model.to_dict(), params=self.sparams, height=h, width=w,
                         segment_index=s, source_frame_range=self.segments.source_range(s))

    def write(self, stream: Iterator, progress, on_frame: Callable[[int, int], None] | None) -> int:
        """Write the labelled frames of ``stream`` (closed here); returns how many were written.
        On an error the partial shard is discarded and a folder this run created and left
        empty is removed."""
        sink = ShardSink(self.out_dir, self.rid, self.opts, self.shard_meta, self.source_hash.result)
        n = 0
        try:
            with progress:
                for index, (h, w), encoded in stream:
                    sink.append(self.segments.index_of(index), h, w, encoded)
                    n += 1
                    progress.advance()
                    if on_frame is not None:
                        on_frame(n, index)
            sink.close()
        except BaseException:
            sink.discard(sys.exc_info())
            raise
        finally:
            stream.close()  # cancels queued frames and joins the label threads
            sink.shutdown()
            self.written += sink.written
        return n

    def finish(self, n_written: int, n_skipped: int, t0: float, setup_seconds: float,
               truncation: str | None = None) -> IngestResult:
        """After :meth:`write` succeeded: remove leftovers of an older run, save the colour model,
        write the manifest and, last, the run record saying ``complete: true`` with every
        shard's pin (the commit point of the run). RecordingError if nothing was decoded at all.
        ``truncation``: how the recording fell short of its header (accepted with
        ``allow_truncated``), kept in the run record."""
        opts, s0 = self.opts, self.plan.first_segment
        if n_written == 0 and s0 == 0:
            raise RecordingError(self.source, f"no frames decoded in the selected range (start {opts.start}, "
                                              f"end {opts.end}, every {opts.every})")
        for p in self.plan.existing.values():
            if p not in self.written:
                p.unlink(missing_ok=True)  # a segment beyond this run's end, left by an older run
        mpath = model_path_for(self.out_dir, self.rid)
        warns = quality_warnings(self.written)
        result = IngestResult(self.out_dir, self.rid, tuple(self.written), self.n_kept + n_written, n_written,
                              n_skipped, s0, time.perf_counter() - t0, self.model, mpath, setup_seconds=setup_seconds,
                              truncation=truncation, warnings=tuple(warns))
        self.model.save(mpath)
        record = {
            "schema": RUN_RECORD_SCHEMA, "complete": True, "tool_version": __version__,
            "recording_id": self.rid, "source_file": str(self.source), "source_sha256": self.source_hash.result(),
            "params": self.sparams, "n_shards": len(self.written), "n_frames": result.n_frames,
            "n_skipped_last_run": n_skipped, "subject_id": opts.subject_id,
            "shards": [{"file": p.name, **shard_pin(p)} for p in self.written]}
        if truncation:
            record["source_truncated"] = truncation
        if warns:
            record["quality_warnings"] = warns
        _write_manifest(self.out_dir, self.rid)
        write_json(run_record_path(self.out_dir, self.rid), record)
        return result


def quality_warnings(shards: list[Path]) -> list[str]:
    """:func:`glovelabel.quality.warnings` over the quality rows of a recording's shards (in
    segment order, so a stretch may run across shards); shards without rows are left out."""
    import numpy as np

    from glovelabel.quality import warnings

    rows, index = [], []
    for p in shards:
        with open_shard(p) as sh:
            q = sh.quality()
            if q is not None:
                rows.append(q)
                index.append(sh.source_index)
    return warnings(np.concatenate(rows), np.concatenate(index)) if rows else []


def _write_manifest(out_dir: Path, rid: str) -> None:
    from glovelabel.manifest import write_manifest

    # other recordings' unfinished runs in the same folder are recorded in the manifest, not refused
    write_manifest(out_dir, finishing=[rid], allow_incomplete=True)


class _Progress:
    """A rich progress bar (frames and frames/s) on stderr, or nothing."""

    def __init__(self, enabled: bool, total: int | None, title: str):
        self.enabled = enabled
        self.total = total
        self.title = title
        self._p = None

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            self._p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                               TextColumn("{task.fields[fps]:.0f} frames/s"), TimeElapsedColumn(),
                               TimeRemainingColumn(), console=Console(stderr=True))
            self._p.__enter__()
            self._task = self._p.add_task(self.title, total=self.total, fps=0.0)
            self._t0 = time.perf_counter()
            self._n = 0
        return self

    def advance(self):
        if self._p is not None:
            self._n += 1
            if self._n % 10 == 0 or self._n == self.total:
                dt = time.perf_counter() - self._t0
                self._p.update(self._task, completed=self._n, fps=self._n / dt if dt > 0 else 0.0)

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.update(self._task, completed=self._n)
            self._p.__exit__(*exc)
