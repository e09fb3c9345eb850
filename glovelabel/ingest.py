"""The ingest pipeline: recording -> colour model -> §3.2 labels -> HDF5 shards (+ model JSON, manifest).

Decoding (PyAV / cv2 / LZFSE, which release the GIL while they decode) and writing (HDF5
calls only) run on the calling thread; labelling + encoding (cv2 labels, then the shard
chunks: deflate of depth and labels, JPEG of the colour; all release the GIL) run on a pool
of threads, at most :func:`queue_depth` frames ahead. See docs/ingest.md for the measured
choices (threads over processes, what each stage costs).

Segments: the selected source frames ``range(start, end, every)`` are cut into segments of
``shard_frames`` *selected positions*; segment ``s`` covers source indices
``[start + s*shard_frames*every, start + (s+1)*shard_frames*every)``. Because the cut depends
only on source indices (not on how many packets decoded), a rerun after a kill reproduces
the same shards and can resume from the first missing one.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from glovelabel import __version__
from glovelabel.colour import ColourModel, ProposalParams, Rect, propose_model, seed_from_rectangles
from glovelabel.errors import ConfigError, InputError, RecordingError, ShardError
from glovelabel.label import Labeller, LabelParams
from glovelabel.readers.base import frame_depth_m, ordered_map, resolved
from glovelabel.shards import DIRECT_COMPRESSIONS
from glovelabel.shards import depth_to_raw  # noqa: F401  (re-exported: part of this module's API)

PARAMS_SCHEMA = "glovelabel.ingest_params"
# Frames in flight between the reading thread and the labelling pool, ~2 MB each at 640x480.
# Since the reading thread also decodes (busy_consumer), 8 let the pool run dry
# now and then: 12-32 gave 1-2 % more frames/s than 8, alike (measured on 640x480). Larger
# frames get fewer, so that what is in flight stays near _QUEUE_BYTES.
_QUEUE_DEPTH = 16
_QUEUE_BYTES = 64 << 20
_BYTES_PER_PIXEL = 6.5  # I420 colour 1.5 + stream depth 2 + its native copy 2 + labels 1


def queue_depth(width: int, height: int) -> int:
    """Frames ingest keeps in flight for frames of ``width`` x ``height`` pixels: 16 at 640x480,
    fewer for larger frames (64 MiB in flight at most, but never fewer than 4)."""
    fit = int(_QUEUE_BYTES // max(1.0, width * height * _BYTES_PER_PIXEL))
    return max(4, min(_QUEUE_DEPTH, fit))


@dataclass(frozen=True)
class SeedSpec:
    """How to obtain the colour model: a file, GrabCut rectangles, or automatic proposal."""

    model_file: str | None = None
    left_rect: Rect | None = None  #: X,Y,W,H pixels of the colour image, applied on every seed frame
    right_rect: Rect | None = None
    seed_frames: tuple[int, ...] = (0,)  #: source frame indices
    swap: bool = False  #: exchange left and right (any method)
    left_hue: float | None = None  #: auto: the glove nearest this OpenCV hue (0..179) is LEFT
    proposal: ProposalParams = ProposalParams()

    def __post_init__(self) -> None:
        if (self.left_rect is None) != (self.right_rect is None):
            raise ConfigError("give both --left and --right rectangles, or neither")
        if self.model_file and self.left_rect is not None:
            raise ConfigError("--model and --left/--right are alternatives: give one of them")
        if not self.seed_frames or min(self.seed_frames) < 0:
            raise ConfigError("--seed-frames must be non-negative frame indices")


@dataclass(frozen=True)
class IngestOptions:
    """Everything that shapes the shards (all of it is recorded in each shard's ``params``)."""

    out_dir: str | None = None  #: default: ./<recording-id>.shards in the current directory
    start: int = 0  #: first source frame index
    end: int | None = None  #: one past the last source frame index (None = to the end)
    every: int = 1  #: keep every N-th source frame
    shard_frames: int = 1000  #: frames per shard (selected frames, not source frames)
    subject_id: str = "unknown"
    recording_id: str | None = None  #: default: the recording's file stem, sanitised
    force: bool = False  #: overwrite shards of another source/parameters
    intrinsics: str | None = None  #: "fx,fy,cx,cy" override (pixels of the colour image)
    depth_scale: float | None = None  #: raw depth units per metre override (e.g. 1000 for mm)
    intrinsics_file: str | None = None
    min_confidence: int = 0  #: Record3D .r3d: depth below this confidence (0..2) is invalid (0 keeps all)
    color_format: str = "jpeg"  #: colour stored for review: jpeg, raw or none
    compression: str = "deflate"  #: lossless filter of depth/labels (see glovelabel.shards)
    depth_unit_m: float = 0.001  #: metres per stored uint16 depth step
    label: LabelParams = field(default_factory=LabelParams)
    threads: bool = True  #: overlap decode / label / write on threads (False: one thread, for tests)
    workers: int | None = None  #: labelling threads (None: one per core, at most 4; 1 with temporal/adapt)

    def __post_init__(self) -> None:
        if self.start < 0:
            raise ConfigError(f"--start must be >= 0, got {self.start}")
        if self.end is not None and self.end <= self.start:
            raise ConfigError(f"--end ({self.end}) must be greater than --start ({self.start})")
        if self.every < 1:
            raise ConfigError(f"--every must be >= 1, got {self.every}")
        if self.min_confidence not in (0, 1, 2):
            raise ConfigError(f"--min-confidence must be 0, 1 or 2, got {self.min_confidence}")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.shard_frames < 1:
            raise ConfigError(f"--shard-frames must be >= 1, got {self.shard_frames}")
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", self.subject_id):
            raise ConfigError(f"--subject must use letters, digits, '_', '.', '-', got {self.subject_id!r}")
        if self.recording_id is not None and not re.fullmatch(r"[A-Za-z0-9_.\-]+", self.recording_id):
            raise ConfigError(f"--recording-id must use letters, digits, '_', '.', '-', got {self.recording_id!r}")


@dataclass(frozen=True)
class IngestResult:
    """What an ingest run produced (paths, counts, speed in frames per second)."""

    out_dir: Path
    recording_id: str
    shards: tuple[Path, ...]
    n_frames: int  #: frames in all shards (kept + written)
    n_written: int  #: frames labelled and written by this run
    n_skipped: int  #: undecodable source packets skipped by the reader (this run)
    n_resumed_shards: int  #: complete shards kept from an earlier, interrupted run
    seconds: float
    model: ColourModel
    model_path: Path
    already_complete: bool = False
    setup_seconds: float = 0.0  #: opening, colour model, hashing: time before the frame loop

    @property
    def fps(self) -> float:
        """Frames written per second of the whole run (setup included)."""
        return self.n_written / self.seconds if self.seconds > 0 else 0.0

    @property
    def loop_fps(self) -> float:
        """Frames written per second of the frame loop alone (decode + label + write)."""
        dt = self.seconds - self.setup_seconds
        return self.n_written / dt if dt > 0 else 0.0


def label_workers(opts: IngestOptions) -> int:
    """Labelling threads for ``opts``: ``opts.workers``, else one per core (at most 4: decoding
    is the limit beyond that); 1 when temporal/adaptive labelling carries state between frames."""
    if opts.label.temporal or opts.label.adapt:
        return 1
    if opts.workers is not None:
        return opts.workers
    return max(1, min(4, os.cpu_count() or 1))


def sanitise_id(text: str) -> str:
    """A recording id from a file stem: anything but letters, digits, '_', '.', '-' becomes '_'."""
    s = re.sub(r"[^A-Za-z0-9_.\-]+", "_", text).strip("._") or "recording"
    return s


def source_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a recording file, or of a frame folder (relative names + contents, sorted)."""
    p = Path(path)
    h = hashlib.sha256()
    files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file())
    for q in files:
        if q is not p:
            h.update(str(q.relative_to(p)).encode() + b"\0")
        with open(q, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def _try(fn, *args) -> Future:
    """``fn(*args)`` as a completed Future (its result or its exception)."""
    f: Future = Future()
    try:
        f.set_result(fn(*args))
    except BaseException as e:  # re-raised by .result() in the caller's thread
        f.set_exception(e)
    return f


def open_recording_for(path: str | os.PathLike, opts: IngestOptions):
    """Open ``path`` with the readers of ``glovelabel.readers`` and the intrinsics/depth overrides."""
    from glovelabel.readers import open_recording

    p = Path(path)
    if not p.exists():
        raise RecordingError(p, "no such file or directory")
    if p.is_file() and p.stat().st_size == 0:
        raise RecordingError(p, "empty file, not a recording")
    return open_recording(p, intrinsics=opts.intrinsics, depth_scale=opts.depth_scale,
                          intrinsics_file=opts.intrinsics_file, min_confidence=opts.min_confidence)


def _check_frame(path: Path, fr, params: LabelParams) -> None:
    if fr.color is None:  # I420 planes only (ContainerRecording.color_rgb off)
        i420 = fr.color_i420
        h, w = i420.shape[0] * 2 // 3, i420.shape[1]
        if (h, w) != fr.shape:
            raise RecordingError(path, f"frame {fr.index}: colour {(h, w)} and depth {fr.shape} "
                                       "are not on the same pixel grid")
        return
    if fr.color.ndim != 3 or fr.color.shape[2] != 3 or fr.color.shape[:2] != fr.shape:
        raise RecordingError(path, f"frame {fr.index}: colour {fr.color.shape} and depth {fr.shape} "
                                   "are not on the same pixel grid")


#: The automatic proposal samples its frames over this many source frames (5 s at 30 fps),
#: so moving gloves can be told from static coloured clutter and a glove that enters the
#: view late is still seen.
PROPOSAL_SPAN = 150


def proposal_indices(rec, start: int, n: int) -> tuple[int, ...]:
    """The ``n`` source frames the automatic proposal reads: every ``PROPOSAL_SPAN // n``-th
    from ``start``; or, for inter-coded colour with at least ``n`` keyframes in the first
    ``2 * PROPOSAL_SPAN`` frames, ``n`` of those keyframes spread evenly (each decodes on its
    own: ~8 frame decodes instead of ~130 on a 1 s GOP)."""
    step = max(1, PROPOSAL_SPAN // n)
    regular = tuple(range(start, start + step * n, step))
    keys = rec.keyframe_indices(start, start + 2 * PROPOSAL_SPAN)
    if keys is None or len(keys) < n:
        return regular
    if n == 1:
        return (keys[0],)
    return tuple(keys[round(i * (len(keys) - 1) / (n - 1))] for i in range(n))


def build_model(path: Path, rec, seed: SeedSpec, params: LabelParams, log: Callable[[str], None],
                start: int = 0) -> ColourModel:
    """Colour model from --model, from GrabCut rectangles on the seed frames, or proposed
    automatically from ``seed.proposal.frames`` frames over the first seconds after ``start``
    (:func:`proposal_indices`)."""
    if seed.model_file:
        model = ColourModel.load(seed.model_file)
        return model.swapped() if seed.swap else model
    frames_idx = seed.seed_frames if seed.left_rect is not None else \
        proposal_indices(rec, start, seed.proposal.frames)
    frames = rec.frames_at(frames_idx)
    if not frames:
        raise RecordingError(path, f"no frames decoded at seed frame indices {list(frames_idx)}")
    for fr in frames:
        _check_frame(path, fr, params)
    valid = [np.count_nonzero((fr.depth >= params.depth_min_m) & (fr.depth <= params.depth_max_m))
             for fr in frames]
    if max(valid) == 0:
        raise RecordingError(path, f"no valid depth in R_D=[{params.depth_min_m}, {params.depth_max_m}] m in "
                                   f"frames {[fr.index for fr in frames]} (depth all invalid, or wrong --depth-scale?)")
    prov = {"recording": path.name, "seed_frames": [fr.index for fr in frames]}
    if seed.left_rect is not None:
        h, w = frames[0].color.shape[:2]
        for name, (x, y, _rw, _rh) in (("--left", seed.left_rect), ("--right", seed.right_rect)):
            if x >= w or y >= h:
                raise ConfigError(f"{name} rectangle starts outside the {w}x{h} colour image")
        n = len(frames)
        model = seed_from_rectangles([f.color for f in frames], [seed.left_rect] * n, [seed.right_rect] * n,
                                     [f.depth for f in frames], depth_min_m=params.depth_min_m,
                                     depth_max_m=params.depth_max_m, provenance=prov)
        model = model.swapped() if seed.swap else model
    else:
        model = propose_model([f.color for f in frames], [f.depth for f in frames], params=seed.proposal,
                              left_hue=seed.left_hue, swap=seed.swap, source=path,
                              depth_min_m=params.depth_min_m, depth_max_m=params.depth_max_m,
                              focal_px=(rec.intrinsics.fx, rec.intrinsics.fy))
        model = ColourModel(model.left, model.right, {**model.provenance, **prov})
        log(f"auto colour model: LEFT hue {model.provenance['hues']['left']:.0f}, RIGHT hue "
            f"{model.provenance['hues']['right']:.0f} ({model.provenance['left_right_rule']})")
    return model


def describe_model(model: ColourModel) -> str:
    """One line per glove: the HSV box in OpenCV units."""
    def r(x):
        return f"H {x.h_lo}..{x.h_hi}{' (wraps)' if x.wraps else ''}  S {x.s_lo}..{x.s_hi}  V {x.v_lo}..{x.v_hi}"
    return f"LEFT  (label 1): {r(model.left)}\nRIGHT (label 2): {r(model.right)}"


def shard_params(opts: IngestOptions, model: ColourModel) -> dict:
    """The JSON-normalised parameters stored in every shard and compared on resume."""
    d = {"schema": PARAMS_SCHEMA, "start": opts.start, "end": opts.end, "every": opts.every,
         "shard_frames": opts.shard_frames, "label": opts.label.to_dict(),
         "colour_ranges": {"left": model.left.to_dict(), "right": model.right.to_dict()},
         "color_format": opts.color_format, "compression": opts.compression,
         "depth_unit_m": opts.depth_unit_m, "intrinsics_override": opts.intrinsics,
         "depth_scale_override": opts.depth_scale}
    if opts.min_confidence:  # only when set: shards made before the option existed still resume
        d["min_confidence"] = opts.min_confidence
    return json.loads(json.dumps(d, sort_keys=True))


def _pipelined(source: Iterator, fn: Callable, workers: int = 1, ahead: int = _QUEUE_DEPTH) -> Iterator:
    """Yield ``fn(x)`` for x in ``source`` in source order: ``source`` runs on the calling thread
    (which also consumes the results), ``fn`` on a pool of ``workers`` threads (``fn`` must then
    be safe to call concurrently), at most ``ahead`` frames in flight.

    Decoding and writing share the calling thread, so a frame needs no hand-off between them
    (a separate decode thread measured ~0.06 ms more CPU per frame and no more frames/s). An
    exception in ``fn`` is re-raised here; on any exit, work not started is cancelled.
    """
    for _, out in ordered_map(fn, source, max(1, workers), "ingest-label", ahead=ahead):
        yield out


def _existing_shards(out_dir: Path, rid: str) -> dict[int, Path]:
    pat = re.compile(re.escape(rid) + r"-(\d{5,})\.h5$")
    out = {}
    for p in out_dir.glob(f"{rid}-*.h5"):
        m = pat.match(p.name)
        if m:
            out[int(m.group(1))] = p
    return out


def _run_record_path(out_dir: Path, rid: str) -> Path:
    return out_dir / f"{rid}.ingest.json"


def model_path_for(out_dir: Path, rid: str) -> Path:
    """Where ingest saves the colour model it used: ``DIR/<rec>.colour.json``."""
    return out_dir / f"{rid}.colour.json"


def ingest(path: str | os.PathLike, opts: IngestOptions = IngestOptions(), seed: SeedSpec = SeedSpec(), *,
           progress: bool = True, log: Callable[[str], None] | None = None,
           on_frame: Callable[[int, int], None] | None = None) -> IngestResult:
    """Ingest one recording into ``opts.out_dir`` (see the module docstring and docs/ingest.md).

    ``on_frame(n_written, source_index)`` is called after each frame is appended (tests use it
    to interrupt a run). Raises :class:`GloveLabelError` subclasses for user-caused problems;
    on any exception the shard being written is discarded and completed shards stay valid.
    """
    from glovelabel.camera import Intrinsics
    from glovelabel.shards import FrameEncoder, ShardMeta, ShardWriter, open_shard, shard_name

    log = log or (lambda s: None)
    path = Path(path)
    t0 = time.perf_counter()
    params = opts.label
    with open_recording_for(path, opts) as rec:
        rid = opts.recording_id or sanitise_id(path.stem if path.is_file() else path.name)
        out_dir = Path(opts.out_dir) if opts.out_dir else Path.cwd() / f"{rid}.shards"
        if out_dir.exists() and not out_dir.is_dir():
            raise InputError(out_dir, "output path exists and is not a directory")
        # the source's SHA-256 (seconds for a multi-GB recording; hashlib releases the GIL) is
        # computed while the colour model is built; a daemon thread, so an error in the model
        # (a bad rectangle, say) is reported at once, not after the hash
        sha_box: list = []
        hasher = threading.Thread(target=lambda: sha_box.append(_try(source_sha256, path)),
                                  name="ingest-sha256", daemon=True)
        hasher.start()
        model = build_model(path, rec, seed, params, log, start=opts.start)
        labeller = Labeller(model, params)
        if getattr(rec, "gives_i420", False) and not params.adapt:
            # the chroma gate (~45 ms of CPU, built once per colour model) is built while the
            # hash finishes and the first frames decode (which do not wait for it)
            labeller.start_chroma_gate()
        sparams = shard_params(opts, model)
        sha: str | None = None

        def source_hash() -> str:
            nonlocal sha
            if sha is None:
                hasher.join()
                sha = sha_box[0].result()
            return sha

        # -- what is already there -----------------------------------------------------------
        existing = _existing_shards(out_dir, rid) if out_dir.is_dir() else {}
        record_p = _run_record_path(out_dir, rid)
        if existing or record_p.is_file():
            source_hash()  # needed now, to tell a resume from another source
        # else the frames start while the hash finishes; each shard gets it when it is finished
        keep: dict[int, Path] = {}
        for s, p in sorted(existing.items()):
            try:
                with open_shard(p) as sh:
                    meta = sh.meta
            except ShardError:
                continue  # unreadable: it is redone (and replaced) below
            if meta.source_sha256 != source_hash() or meta.params != sparams:
                if not opts.force:
                    what = "another source file" if meta.source_sha256 != source_hash() else "other parameters"
                    raise InputError(p, f"existing shard was made from {what}; pass --force to overwrite, "
                                        "or choose another -o DIR")
                continue
            keep[s] = p
        if opts.force:
            # nothing is deleted up front: shards are replaced one by one (atomic rename) and
            # leftovers of an older, longer run are removed only after this run succeeded
            keep = {}
        s0 = 0
        while s0 in keep:
            s0 += 1
        mpath = model_path_for(out_dir, rid)
        if record_p.is_file() and not opts.force:
            try:
                rec_prev = json.loads(record_p.read_text())
            except (OSError, ValueError):
                rec_prev = {}
            n_prev = int(rec_prev.get("n_shards", -1))
            if (rec_prev.get("complete") and rec_prev.get("source_sha256") == source_hash()
                    and rec_prev.get("params") == sparams and n_prev == s0):
                shards = tuple(keep[s] for s in range(s0))
                n = int(rec_prev.get("n_frames", 0))
                return IngestResult(out_dir, rid, shards, n, 0, 0, s0, time.perf_counter() - t0, model, mpath,
                                    already_complete=True)
        if s0:
            log(f"resuming: {s0} complete shard(s) kept, continuing at shard {s0}")

        # -- write ------------------------------------------------------------------------------
        created_dir = not out_dir.exists()
        out_dir.mkdir(parents=True, exist_ok=True)
        seg_src = opts.shard_frames * opts.every  # source frames per segment
        first = opts.start + s0 * seg_src
        n_total = rec.n_frames
        end = opts.end
        if n_total is not None:
            end = n_total if end is None else min(end, n_total)
        n_expected = None if end is None else max(0, len(range(first, end, opts.every)))
        skipped0 = int(getattr(rec, "n_skipped", 0) or 0)
        intr: Intrinsics = rec.intrinsics
        seg_of = lambda idx: (idx - opts.start) // seg_src  # noqa: E731

        label_seg = [None]
        enc: list = [None]  # the FrameEncoder, made for the first frame's size
        workers = label_workers(opts)

        def label_one(fr):
            # Everything heavy per frame happens here, on `workers` threads, off the writing
            # thread, in calls that release the GIL: labelling, depth to uint16, deflate, JPEG.
            # Frames are labelled independently unless temporal/adapt carry state (then one worker).
            fr = resolved(fr)  # a container frame's conversion (colour to RGB, depth) runs here too
            _check_frame(path, fr, params)
            # temporal/adaptive state restarts at each segment so a resumed segment is labelled
            # exactly as in an uninterrupted run
            if seg_of(fr.index) != label_seg[0]:
                labeller.reset()
                label_seg[0] = seg_of(fr.index)
            raw = getattr(fr, "depth_raw", None)
            unit = getattr(fr, "depth_unit_m", 0.0)
            depth = fr.depth
            i420 = getattr(fr, "color_i420", None)  # lets the labeller skip the HSV test where no glove can be
            lab = labeller.label(fr.color, depth, i420=i420) if depth is not None else \
                labeller.label(fr.color, raw, unit, i420=i420)
            if raw is None or unit != opts.depth_unit_m:  # the stream's integers are in another unit
                raw = depth_to_raw(frame_depth_m(fr), opts.depth_unit_m)
            if enc[0] is None:
                h, w = fr.shape
                enc[0] = FrameEncoder(h, w, color_format=opts.color_format, compression=opts.compression,
                                      depth_unit_m=opts.depth_unit_m)
            return fr.index, fr.shape, enc[0].encode(raw, lab, fr.color, fr.index, fr.timestamp, where=path,
                                                   color_i420=i420,
                                                   color_jpeg=getattr(fr, "color_jpeg", None))

        if end is not None and first >= end:
            frames = iter(())  # every segment is already complete (killed before the run record)
        else:
            if opts.threads:
                rec.prefetch = 0  # the labelling pool's queue is the read-ahead: one hand-off fewer
            if hasattr(rec, "depth_metres"):
                rec.depth_metres = False  # labels come from the stream's integers (same labels)
            if hasattr(rec, "busy_consumer") and opts.threads and opts.compression in DIRECT_COMPRESSIONS:
                # the labelling pool keeps the cores busy and the writing thread is light (with
                # lzf/gzip HDF5 compresses there, and decoding there too made it the limit: -13 %)
                rec.busy_consumer = True
            if hasattr(rec, "color_rgb") and opts.color_format != "raw":
                rec.color_rgb = False  # labels and review JPEG come from the I420 planes (same result)
            # the decoding thread (which also writes) only decodes: conversions run on the pool
            rec.defer_convert = True
            frames = rec.frames(start=first, end=end, every=opts.every)
        written: list[Path] = [keep[s] for s in range(s0)]
        n_written = 0
        n_kept = 0
        for s in range(s0):
            with open_shard(keep[s]) as sh:
                n_kept += len(sh)
        stack = ExitStack()
        writer = None
        cur_seg = None
        bar = _Progress(progress, n_expected, f"ingest {rid}")
        setup_seconds = time.perf_counter() - t0
        stream = _pipelined(frames, label_one, workers, queue_depth(intr.width, intr.height)) if opts.threads \
            else map(label_one, frames)
        import cv2

        cv2_threads = cv2.getNumThreads()
        if opts.threads:
            # the stages already keep the cores busy; OpenCV's own worker threads on top cost
            # ~0.3 ms CPU per frame in synchronisation for no wall-time gain (measured)
            cv2.setNumThreads(1)
        # a finished shard's fsync and rename run on their own thread while the next shard is
        # written (~0.07 s per 1000-frame shard that stalled the pipeline); all are awaited below
        commit_pool = ThreadPoolExecutor(1, thread_name_prefix="ingest-commit")
        commits: list = []

        def open_writer(s: int, h: int, w: int) -> tuple[ExitStack, ShardWriter]:
            lo = opts.start + s * seg_src
            hi = lo + seg_src if end is None else min(lo + seg_src, end)
            it = intr if (intr.width, intr.height) == (w, h) else intr.resized(w, h)
            meta = ShardMeta(recording_id=rid, subject_id=opts.subject_id, source_file=path.name,
                             source_sha256=sha or "", intrinsics=it, depth_unit_m=opts.depth_unit_m,
                             depth_range_m=(params.depth_min_m, params.depth_max_m),
                             colour_model=model.to_dict(), params=sparams, height=h, width=w,
                             segment_index=s, source_frame_range=(lo, hi))
            st = ExitStack()
            return st, st.enter_context(ShardWriter(out_dir / shard_name(rid, s), meta, color_format=opts.color_format,
                                                    compression=opts.compression, overwrite=True))

        try:
            with bar:
                for index, (h, w), encoded in stream:
                    s = seg_of(index)
                    if s != cur_seg:
                        if writer is not None:
                            writer.update_meta(source_sha256=source_hash())
                            stack.pop_all()  # the writer's exit is the commit below
                            commits.append(writer.close_async(commit_pool))
                            written.append(writer.path)
                        stack, writer = open_writer(s, h, w)
                        cur_seg = s
                    writer.append_encoded(encoded)
                    n_written += 1
                    bar.advance()
                    if on_frame is not None:
                        on_frame(n_written, index)
            if writer is not None:
                writer.update_meta(source_sha256=source_hash())
                stack.close()
                written.append(writer.path)
                writer = None
            for c in commits:
                c.result()
        except BaseException:
            stack.__exit__(*sys.exc_info())  # discards the partial shard
            commit_pool.shutdown(wait=True)  # shards finished before the error stay complete
            if created_dir and not any(out_dir.iterdir()):
                out_dir.rmdir()  # a failed first run leaves no empty folder behind
            raise
        finally:
            if hasattr(stream, "close"):
                stream.close()  # cancels queued frames and joins the label threads
            commit_pool.shutdown(wait=True)
            cv2.setNumThreads(cv2_threads)
        if n_written == 0 and s0 == 0:
            raise RecordingError(path, f"no frames decoded in the selected range (start {opts.start}, "
                                       f"end {opts.end}, every {opts.every})")
        n_skipped = int(getattr(rec, "n_skipped", 0) or 0) - skipped0
        for p in existing.values():
            if p not in written:
                p.unlink(missing_ok=True)  # a segment beyond this run's end, left by an older run
        seconds = time.perf_counter() - t0
        result = IngestResult(out_dir, rid, tuple(written), n_kept + n_written, n_written, n_skipped, s0,
                              seconds, model, mpath, setup_seconds=setup_seconds)
        from glovelabel.atomic import write_json

        model.save(mpath)
        write_json(record_p, {"schema": "glovelabel.ingest_record", "complete": True, "tool_version": __version__,
                              "recording_id": rid, "source_file": str(path), "source_sha256": source_hash(),
                              "params": sparams, "n_shards": len(written), "n_frames": result.n_frames,
                              "n_skipped_last_run": n_skipped, "subject_id": opts.subject_id,
                              "shards": [p.name for p in written]})
        _write_manifest(out_dir)
        return result


def _write_manifest(out_dir: Path) -> None:
    try:
        from glovelabel.manifest import write_manifest
    except ImportError:  # manifest module not available: the shards are still self-describing
        return
    write_manifest(out_dir)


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
