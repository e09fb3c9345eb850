"""What shapes an ingest run: the seeding and ingest options, the result, and the values
derived from options alone (labelling threads, frames in flight, the shards' parameters)."""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from glovelabel.colour import ColourModel, ProposalParams, Rect
from glovelabel.errors import ConfigError
from glovelabel.label import LabelParams
from glovelabel.shards.schema import INGEST_PARAMS_SCHEMA

PARAMS_SCHEMA = INGEST_PARAMS_SCHEMA
#: Frames in flight between the reading thread and the labelling pool at 640x480 (~2 MB each).
#: The reading thread also decodes (ReadOptions.busy_consumer), so a shallower queue lets the
#: pool run dry now and then (measurements: docs/adr/0010-ingest-throughput.md). Larger frames
#: get fewer, so that what is in flight stays near _QUEUE_BYTES.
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
    color_topic: str | None = None  #: ROS bags: the colour image topic (None: the RealSense layout's)
    depth_topic: str | None = None  #: ROS bags: the depth image topic
    color_format: str = "jpeg"  #: colour stored for review: jpeg, raw or none
    compression: str = "deflate"  #: lossless filter of depth/labels (see glovelabel.shards)
    depth_unit_m: float = 0.001  #: metres per stored uint16 depth step
    label: LabelParams = field(default_factory=LabelParams)
    threads: bool = True  #: overlap decode / label / write on threads (False: one thread, for tests)
    workers: int | None = None  #: labelling threads (None: one per core, at most 4; 1 with temporal/adapt)
    #: accept a recording that ends before its header says (its decodable frames become a complete
    #: run, the run record notes the truncation); otherwise such a run stops unfinished, exit 2
    allow_truncated: bool = False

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
        if self.intrinsics is not None:
            check_intrinsics_text(self.intrinsics)
        if self.depth_scale is not None and not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise ConfigError(f"--depth-scale must be a positive number of raw depth units per metre, "
                              f"got {self.depth_scale}")
        if not (math.isfinite(self.depth_unit_m) and self.depth_unit_m > 0):
            raise ConfigError(f"depth_unit_m must be positive, got {self.depth_unit_m}")


def check_intrinsics_text(text: str) -> tuple[float, float, float, float]:
    """``--intrinsics fx,fy,cx,cy``: four finite numbers (pixels), fx and fy positive, cx and cy not
    negative; ConfigError naming the option otherwise."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise ConfigError(f"--intrinsics must be fx,fy,cx,cy (four numbers, pixels), got {text!r}")
    fx, fy, cx, cy = values
    if not all(math.isfinite(v) for v in values) or fx <= 0 or fy <= 0 or cx < 0 or cy < 0:
        raise ConfigError(f"--intrinsics needs finite values, fx and fy positive, cx and cy >= 0, got {text!r}")
    return values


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
    truncation: str | None = None  #: how the recording fell short of its header (allow_truncated)
    #: what the quality signals say looks wrong, naming the frames (glovelabel.quality.warnings)
    warnings: tuple[str, ...] = ()

    @property
    def fps(self) -> float:
        """Frames written per second of the whole run (setup included)."""
        return self.n_written / self.seconds if self.seconds > 0 else 0.0

    @property
    def loop_fps(self) -> float:
        """Frames written per second of the frame loop alone (decode + label + write)."""
        dt = self.seconds - self.setup_seconds
        return self.n_written / dt if dt > 0 else 0.0


def recording_id(path: Path, opts: IngestOptions) -> str:
    """``opts.recording_id``, else the file stem (folder name) of ``path``, sanitised."""
    return opts.recording_id or sanitise_id(path.stem if path.is_file() else path.name)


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
    for key in ("color_topic", "depth_topic"):  # another topic is another source: no resuming across
        if getattr(opts, key) is not None:
            d[key] = getattr(opts, key)
    return json.loads(json.dumps(d, sort_keys=True))


