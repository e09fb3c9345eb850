"""The ingest pipeline: recording -> colour model -> §3.2 labels -> HDF5 shards (+ model JSON, manifest).

:func:`ingest` reads as the run goes:

1. open the recording (:mod:`.source`) and start hashing it on a thread;
2. build the colour model (:mod:`.seeding`: a file, GrabCut rectangles or the automatic proposal);
3. plan the run from what is on disk (:mod:`.plan`: a pure resume plan; the source range is cut
   into segments of ``shard_frames`` selected frames, so a rerun after a kill reproduces the same
   shards and resumes from the first missing one);
4. run the frame pipeline (:mod:`.pipeline`): decode on the calling thread, label + encode on a
   pool of threads, at most :func:`queue_depth` frames ahead, in source order;
5. write the segments (:mod:`.writer`): one shard per segment, committed on a thread, then the
   run record and the manifest.

See docs/ingest.md for the measured choices (threads over processes, what each stage costs).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

from glovelabel.errors import InputError, RecordingError
from glovelabel.ingest.options import (
    PARAMS_SCHEMA,
    IngestOptions,
    IngestResult,
    SeedSpec,
    label_workers,
    queue_depth,
    recording_id,
    sanitise_id,
    shard_params,
)
from glovelabel.ingest.pipeline import (
    FrameLabeller,
    _pipelined,
    labelled_frames,
    opencv_single_threaded,
    read_options,
    start_labeller,
)
from glovelabel.ingest.plan import Segments, model_path_for, plan_resume
from glovelabel.ingest.seeding import PROPOSAL_SPAN, build_model, describe_model, proposal_indices
from glovelabel.ingest.source import SourceHash, open_recording_for, source_sha256
from glovelabel.ingest.writer import RunWriter, _Progress, locked_output
from glovelabel.label import Labeller
from glovelabel.shards import depth_to_raw  # noqa: F401  (re-exported: part of this module's API)

__all__ = ["ingest", "IngestOptions", "IngestResult", "SeedSpec", "PARAMS_SCHEMA", "PROPOSAL_SPAN", "build_model",
           "describe_model", "depth_to_raw", "label_workers", "model_path_for", "open_recording_for",
           "proposal_indices", "queue_depth", "read_options", "sanitise_id", "shard_params", "source_sha256",
           "_pipelined"]


def ingest(path: str | os.PathLike, opts: IngestOptions = IngestOptions(), seed: SeedSpec = SeedSpec(), *,
           progress: bool = True, log: Callable[[str], None] | None = None,
           on_frame: Callable[[int, int], None] | None = None) -> IngestResult:
    """Ingest one recording into ``opts.out_dir`` (see the module docstring and docs/ingest.md).

    ``on_frame(n_written, source_index)`` is called after each frame is appended (tests use it
    to interrupt a run). Raises :class:`GloveLabelError` subclasses for user-caused problems;
    on any exception the shard being written is discarded and completed shards stay valid.
    """
    log = log or (lambda s: None)
    path = Path(path)
    t0 = time.perf_counter()
    with open_recording_for(path, opts) as rec:
        rid = recording_id(path, opts)
        out_dir = Path(opts.out_dir) if opts.out_dir else Path.cwd() / f"{rid}.shards"
        if out_dir.exists() and not out_dir.is_dir():
            raise InputError(out_dir, "output path exists and is not a directory")
        # one writer per folder: a second ingest into it is refused before it does any work
        with locked_output(out_dir, f"ingest {path.name}"), SourceHash(path) as sha:
            model = build_model(path, rec, seed, opts.label, log, start=opts.start)
            labeller = start_labeller(Labeller(model, opts.label), rec, adapt=opts.label.adapt)
            return _run(path, rec, rid, out_dir, opts, model, labeller, sha, progress, log, on_frame, t0)


def _run(path, rec, rid, out_dir, opts, model, labeller, sha, progress, log, on_frame, t0) -> IngestResult:
    """Steps 3 to 5 of the module docstring, while the output folder's lock is held."""
    sparams = shard_params(opts, model)
    plan = plan_resume(out_dir, rid, sparams, sha.result, force=opts.force)
    if plan.already_complete:
        return IngestResult(out_dir, rid, plan.kept_shards, plan.complete_frames, 0, 0, plan.first_segment,
                            time.perf_counter() - t0, model, model_path_for(out_dir, rid),
                            already_complete=True)
    if plan.first_segment:
        log(f"resuming: {plan.first_segment} complete shard(s) kept, continuing at shard "
            f"{plan.first_segment}")
    segments = Segments.of(opts, rec.n_frames)
    skipped0 = rec.n_skipped
    run = RunWriter(out_dir, rid, path, opts, model, sparams, rec.intrinsics, segments, plan, sha)
    bar = _Progress(progress, segments.n_selected_from(plan.first_segment), f"ingest {rid}")
    setup_seconds = time.perf_counter() - t0
    stream = labelled_frames(rec, FrameLabeller(path, labeller, opts, segments), opts, segments,
                             segments.first_source(plan.first_segment))
    with opencv_single_threaded(opts.threads):
        n_written = run.write(stream, bar, on_frame)
    truncation = _truncation(path, rec, opts)
    return run.finish(n_written, rec.n_skipped - skipped0, t0, setup_seconds, truncation)


def _truncation(path: Path, rec, opts: IngestOptions) -> str | None:
    """How the recording fell short of its header (the reader notes it when a read reaches the
    end), or None. Refused unless ``opts.allow_truncated``: the shards written stay, but the run
    record still says unfinished, so no reader takes them for the whole recording."""
    if not rec.source_info.get("truncated"):
        return None
    what = rec.source_info.get("truncation") or "the stream ends in an error"
    if not opts.allow_truncated:
        raise RecordingError(path, f"truncated recording ({what}); the frames before the cut are written but the "
                                   "run is left unfinished: pass --allow-truncated to accept them as the whole "
                                   "recording")
    return what
