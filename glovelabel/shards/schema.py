"""Names, versions and per-shard metadata of the ``glovelabel.seg`` shard format.

Everything a writer, reader or validator must agree on and that is not pixel data: the schema
name and version, the settings' names, the review :class:`Status` codes, :class:`ShardMeta`
(the root attributes) and the file names (``docs/formats/seg-shard.md``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, fields
from datetime import datetime, timezone
from enum import IntEnum
from pathlib import Path

import numpy as np

from glovelabel import __version__
from glovelabel.atomic import json_default
from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M, Intrinsics

SCHEMA = "glovelabel.seg"
#: 2: per-chunk checksums (``crc32`` dataset / Fletcher-32) and the ``meta_sha256`` attribute
#: (docs/adr/0012-shard-integrity.md); version 1 shards are still read, but validate cannot
#: vouch for their data
SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)
PARTIAL_SUFFIX = ".partial"
#: Lossless filter for depth and labels. ``deflate``: HDF5's standard deflate filter at level 1,
#: no shuffle, each chunk compressed by the writer itself (ISA-L) and stored with
#: ``write_direct_chunk``, so any HDF5 reader can read it and the compression can run on the
#: caller's threads (why it is the default: docs/adr/0002-shard-format.md). The others go
#: through h5py's own filter pipeline.
DEFAULT_COMPRESSION = "deflate"
COMPRESSIONS = ("deflate", "lzf", "gzip-1", "gzip-4", "gzip-6", "gzip-9", "none")
#: Compressions whose chunks FrameEncoder.encode makes itself (on the caller's thread, e.g. ingest's
#: pool); the others are applied by HDF5 inside ShardWriter.append_encoded, on the writing thread
DIRECT_COMPRESSIONS = ("deflate", "none")
COLOR_FORMATS = ("jpeg", "raw", "none")
DEFAULT_JPEG_QUALITY = 95
LABEL_VALUES = (0, 1, 2)
CLASS_NAMES = ("background", "left", "right")

#: ``manifest.json``: an index of shards (written by :mod:`glovelabel.manifest`, read by
#: :func:`glovelabel.shards.find.read_manifest`).
MANIFEST_NAME = "manifest.json"
MANIFEST_SCHEMA = "glovelabel.seg.manifest"
MANIFEST_VERSION = 2
#: ``<rec>.ingest.json`` beside the shards: the ingest run record (written with ``complete:
#: false`` before the first shard, ``true`` with every shard's pin after the last)
RUN_RECORD_SUFFIX = ".ingest.json"
RUN_RECORD_SCHEMA = "glovelabel.ingest_record"
#: the ``params`` schema of shards that ingest writes: such a shard needs its run record
INGEST_PARAMS_SCHEMA = "glovelabel.ingest_params"
#: lock file of a folder being written (glovelabel.lockfile.OutputLock)
LOCK_NAME = ".glovelabel.lock"


class Status(IntEnum):
    """Review status of a frame (stored as uint8; lower-case names in the CLI and JSON)."""

    UNREVIEWED = 0
    ACCEPTED = 1
    REJECTED = 2
    EDITED = 3

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def parse(cls, text: str | int | "Status") -> "Status":
        """A status from its lower/upper-case name or integer code; ValueError otherwise."""
        if isinstance(text, Status):
            return text
        if isinstance(text, (int, np.integer)):
            return cls(int(text))
        try:
            return cls[str(text).strip().upper()]
        except KeyError:
            names = ", ".join(s.label for s in cls)
            raise ValueError(f"unknown status {text!r} (choose from {names})") from None

    @classmethod
    def parse_list(cls, text: str) -> list["Status"]:
        """Comma-separated names (``"accepted,edited"``) to statuses, order kept, no duplicates."""
        out: list[Status] = []
        for part in text.split(","):
            if part.strip():
                s = cls.parse(part)
                if s not in out:
                    out.append(s)
        if not out:
            raise ValueError("empty status list")
        return out


def attr_str(v) -> str:
    """An HDF5 string attribute as ``str`` (h5py gives ``bytes`` for some files)."""
    return v.decode() if isinstance(v, bytes) else str(v)


@dataclass(frozen=True)
class ShardMeta:
    """Per-shard metadata, stored as root attributes.

    ``intrinsics`` are pixels at ``width`` x ``height`` (the stored frame size);
    ``depth_unit_m`` is metres per uint16 depth step; ``depth_range_m`` the valid range R_D in
    metres; ``source_frame_range`` the half-open range of source frame indices this segment
    covers (left at (0, 0), the writer fills in [first, last + 1) of the appended frames).
    """

    recording_id: str
    subject_id: str
    source_file: str
    source_sha256: str
    intrinsics: Intrinsics
    depth_unit_m: float = 0.001
    depth_range_m: tuple[float, float] = (DEPTH_MIN_M, DEPTH_MAX_M)
    colour_model: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    tool_version: str = __version__
    created: str = ""
    height: int = 0
    width: int = 0
    segment_index: int = 0
    source_frame_range: tuple[int, int] = (0, 0)

    def __post_init__(self) -> None:
        # Size defaults to the intrinsics' resolution so callers need not repeat it.
        if not self.height:
            object.__setattr__(self, "height", int(self.intrinsics.height))
        if not self.width:
            object.__setattr__(self, "width", int(self.intrinsics.width))
        if not self.created:
            object.__setattr__(self, "created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
        object.__setattr__(self, "depth_range_m", tuple(float(v) for v in self.depth_range_m))
        object.__setattr__(self, "source_frame_range", tuple(int(v) for v in self.source_frame_range))

    def to_attrs(self) -> dict:
        """Root attributes: strings and numbers as-is, dicts and intrinsics as JSON strings."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Intrinsics):
                v = json.dumps(v.to_dict())
            elif isinstance(v, dict):
                v = json.dumps(v, sort_keys=True, default=json_default)
            elif isinstance(v, tuple):
                v = np.asarray(v)
            out[f.name] = v
        return out

    @classmethod
    def from_attrs(cls, attrs) -> "ShardMeta":
        """Inverse of :meth:`to_attrs`; KeyError/ValueError on a missing or malformed field."""
        def s(name):
            return attr_str(attrs[name])

        return cls(
            recording_id=s("recording_id"),
            subject_id=s("subject_id"),
            source_file=s("source_file"),
            source_sha256=s("source_sha256"),
            intrinsics=Intrinsics.from_dict(json.loads(s("intrinsics"))),
            depth_unit_m=float(attrs["depth_unit_m"]),
            depth_range_m=tuple(float(v) for v in np.asarray(attrs["depth_range_m"]).ravel()),
            colour_model=json.loads(s("colour_model")),
            params=json.loads(s("params")),
            tool_version=s("tool_version"),
            created=s("created"),
            height=int(attrs["height"]),
            width=int(attrs["width"]),
            segment_index=int(attrs["segment_index"]),
            source_frame_range=tuple(int(v) for v in np.asarray(attrs["source_frame_range"]).ravel()),
        )

    def to_dict(self) -> dict:
        """JSON-friendly dict (intrinsics as a dict, tuples as lists)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["intrinsics"] = self.intrinsics.to_dict()
        d["depth_range_m"] = list(self.depth_range_m)
        d["source_frame_range"] = list(self.source_frame_range)
        return d


def shard_name(recording_id: str, segment_index: int) -> str:
    """File name of segment ``segment_index`` of a recording: ``<rec>-<idx:05d>.h5``."""
    return f"{recording_id}-{segment_index:05d}.h5"


def run_record_path(out_dir: str | os.PathLike, rid: str) -> Path:
    """Where ingest records its run of recording ``rid``: ``DIR/<rid>.ingest.json``."""
    return Path(out_dir) / f"{rid}{RUN_RECORD_SUFFIX}"


def partial_path(path: str | os.PathLike) -> Path:
    """Temporary name a shard has while it is being written (``<path>.partial``)."""
    p = Path(path)
    return p.with_name(p.name + PARTIAL_SUFFIX)
