"""HDF5 segmentation shards: writer, lazy reader and validator (schema ``glovelabel.seg`` v1).

One shard holds one recording segment: per frame depth (uint16 in ``depth_unit_m`` steps,
0 = invalid), labels (uint8: 0 background, 1 left, 2 right), the colour image (JPEG bytes or
raw RGB), review status, source frame index and timestamp. Every per-frame dataset is chunked
one frame per chunk, so reading frame k decompresses only frame k. The layout is documented
in ``docs/formats/seg-shard.md``.

A shard is written to ``<path>.partial`` with root attribute ``complete = 0``; only
:meth:`ShardWriter.close` sets ``complete = 1`` and renames it to ``<path>``. A killed writer
therefore leaves at most a ``*.partial`` file that readers refuse.
"""

from __future__ import annotations

import contextlib
import json
import os
from concurrent.futures import Future
from dataclasses import dataclass, field, fields, replace
from datetime import datetime, timezone
from enum import IntEnum
from pathlib import Path
from typing import Iterable

import h5py
import numpy as np

from glovelabel import __version__
from glovelabel.atomic import json_default
from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M, Intrinsics
from glovelabel.errors import ShardError

SCHEMA = "glovelabel.seg"
SCHEMA_VERSION = 1
PARTIAL_SUFFIX = ".partial"
#: Lossless filter for depth and labels. ``deflate``: HDF5's standard deflate filter at level 1,
#: no shuffle, each chunk compressed by the writer itself (ISA-L when the ``isal`` package is
#: installed, else zlib) and stored with ``write_direct_chunk``: ~0.6 ms for a 640x480 depth
#: frame against ~1.9 ms for h5py's lzf+shuffle, smaller, and readable by any HDF5 reader
#: (see tools/bench/bench_shards.py and docs/adr/0002-shard-format.md). The others go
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
# Capacity grows geometrically so appends do not resize every dataset on every frame.
_GROW_MIN = 64
_COLOR_BATCH = 16  #: JPEG frames per vlen write (see ShardWriter.append_encoded)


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
            v = attrs[name]
            return v.decode() if isinstance(v, bytes) else str(v)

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


def partial_path(path: str | os.PathLike) -> Path:
    """Temporary name a shard has while it is being written (``<path>.partial``)."""
    p = Path(path)
    return p.with_name(p.name + PARTIAL_SUFFIX)


def _filter_kwargs(compression: str) -> dict:
    if compression == "none":
        return {}
    if compression == "deflate":
        return {"compression": "gzip", "compression_opts": 1}
    if compression == "lzf":
        return {"compression": "lzf", "shuffle": True}
    if compression.startswith("gzip-"):
        return {"compression": "gzip", "compression_opts": int(compression[5:]), "shuffle": True}
    raise ValueError(f"unknown compression {compression!r} (choose from {', '.join(COMPRESSIONS)})")


def encode_jpeg(color_rgb: np.ndarray, quality: int = DEFAULT_JPEG_QUALITY) -> np.ndarray:
    """HxWx3 uint8 RGB to JPEG bytes (as a 1-D uint8 array)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(color_rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.reshape(-1)


def _full_range(y: np.ndarray, *chroma: np.ndarray) -> tuple[np.ndarray, ...]:
    """BT.601 video range (Y 16..235, Cb/Cr 16..240) to the full range JFIF assumes: clamp, then
    one scale-and-round pass per plane (half the time of cv2.LUT here, same values). Returns the
    luma plane, then each chroma plane given."""
    import cv2

    ay, ac = 255.0 / 219.0, 255.0 / 224.0
    out = [cv2.convertScaleAbs(cv2.max(y, 16), alpha=ay, beta=-16.0 * ay)]
    for c in chroma:
        out.append(cv2.convertScaleAbs(cv2.min(cv2.max(c, 16), 240), alpha=ac, beta=128.0 - 128.0 * ac))
    return tuple(out)


def _simplejpeg():
    try:
        import simplejpeg

        return simplejpeg
    except ImportError:  # an optional speed-up: without it colour goes through RGB and OpenCV
        return None


def encode_jpeg_i420(i420, quality: int = DEFAULT_JPEG_QUALITY) -> np.ndarray | None:
    """JPEG bytes (1-D uint8) straight from a decoder's I420 planes: ``(3H/2) x W`` uint8, Y then
    U then V, or :class:`glovelabel.camera.I420Planes`; BT.601 video range (what H.264/HEVC
    decoders give). None if simplejpeg is missing
    or the layout does not fit (the caller then encodes RGB with :func:`encode_jpeg`).

    Decodes to the same colours as the RGB that :func:`glovelabel.readers.container.frame_rgb`
    makes of the planes, ~0.2 ms cheaper per 640x480 frame than RGB through OpenCV, and it
    keeps the decoder's chroma instead of subsampling an upsampled copy a second time.
    """
    sj = _simplejpeg()
    rows, w = i420.shape
    h = rows * 2 // 3
    if sj is None or i420.dtype != np.uint8 or h * 3 != rows * 2 or h % 2 or w % 2:
        return None
    from glovelabel.camera import i420_planes

    y, u, v = _full_range(*i420_planes(i420))
    return np.frombuffer(sj.encode_jpeg_yuv_planes(y, u, v, quality=int(quality)), np.uint8)


def _encode_review_jpeg(color_rgb: np.ndarray, i420: np.ndarray | None, quality: int) -> np.ndarray:
    out = encode_jpeg_i420(i420, quality) if i420 is not None else None
    if out is None:
        if color_rgb is None:  # planes only, and no simplejpeg to encode them
            from glovelabel.camera import i420_to_rgb

            color_rgb = i420_to_rgb(i420)
        out = encode_jpeg(color_rgb, quality)
    return out


def decode_jpeg(data: np.ndarray) -> np.ndarray:
    """JPEG bytes (1-D uint8) to HxWx3 uint8 RGB; ValueError if undecodable."""
    import cv2

    bgr = cv2.imdecode(np.asarray(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("undecodable JPEG")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _deflate_fn():
    """zlib-format level-1 compressor: ISA-L (~4x faster, same format) if installed, else zlib."""
    try:
        from isal import isal_zlib

        return lambda b: isal_zlib.compress(b, 1)
    except ImportError:
        import zlib

        return lambda b: zlib.compress(b, 1)


_deflate = _deflate_fn()


class _Flusher:
    """Makes a file's written data durable on a background thread while it is still being
    written: :meth:`request` asks for an ``fdatasync`` of ``fd`` (requests made while one runs
    are merged into the next). The writer's final fsync then has only the last few MB and the
    closing metadata left: ~4 ms instead of ~20 ms for a 300-frame 640x480 shard and ~2 instead
    of 45-70 ms for a 1000-frame one, time in which nothing else of the run overlapped."""

    def __init__(self, fd: int):
        import threading

        self.fd = fd
        self._wake = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="shard-flush", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wake.set()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stop:
                return
            with contextlib.suppress(OSError):  # the final fsync reports real I/O errors
                os.fdatasync(self.fd)

    def stop(self) -> None:
        """Wait for a sync in progress, end the thread and close ``fd``."""
        self._stop = True
        self._wake.set()
        self._thread.join()
        with contextlib.suppress(OSError):
            os.close(self.fd)


#: bytes appended to a shard between two background syncs (~40 frames at 640x480)
_WRITEBACK_BYTES = 4 << 20
#: False where a background sync is not available (no ``os.fdatasync``, e.g. macOS, Windows)
_BACKGROUND_SYNC = hasattr(os, "fdatasync")


def depth_to_raw(depth_m: np.ndarray, unit_m: float) -> np.ndarray:
    """float32 metres (NaN invalid) to uint16 steps of ``unit_m`` metres (0 = invalid or out of range).

    Same values as ``camera.depth_to_uint16`` (round half to even), but in cv2, which releases
    the GIL, so it can run on a worker thread beside decoding.
    """
    import cv2

    d = np.asarray(depth_m, dtype=np.float32)
    valid = cv2.inRange(d, 0.0, 65535.0 * unit_m)  # NaN, inf and negatives fail
    raw = cv2.multiply(d, 1.0 / unit_m, dtype=cv2.CV_16U)
    return cv2.bitwise_and(raw, raw, mask=valid)


@dataclass(frozen=True)
class EncodedFrame:
    """One frame ready for :meth:`ShardWriter.append_encoded`: chunks already compressed.

    ``depth`` / ``labels`` are the chunk bytes (``deflate`` / ``none``) or the arrays (filters
    h5py applies itself); ``color`` is JPEG bytes, a Future of them (still encoding on a pool),
    an HxWx3 array or None; ``key`` ties it to the encoder settings it was made with.
    """

    depth: bytes | np.ndarray
    labels: bytes | np.ndarray
    color: np.ndarray | Future | None
    source_index: int
    timestamp: float
    status: int
    key: tuple
    color_from_source: bool = False  #: ``color`` is the recording's own JPEG, stored unchanged


class FrameEncoder:
    """Validates and encodes frames for shards of one size and format; thread-safe.

    All the per-frame heavy work (depth metres -> uint16, deflate, JPEG) is here and releases
    the GIL, so callers can run it on worker threads while HDF5 writes stay on one thread.
    ``height`` x ``width`` in pixels; ``depth_unit_m`` metres per stored depth step.
    """

    def __init__(self, height: int, width: int, *, color_format: str = "jpeg",
                 compression: str = DEFAULT_COMPRESSION, jpeg_quality: int = DEFAULT_JPEG_QUALITY,
                 depth_unit_m: float = 0.001):
        if color_format not in COLOR_FORMATS:
            raise ValueError(f"unknown color_format {color_format!r} (choose from {', '.join(COLOR_FORMATS)})")
        _filter_kwargs(compression)  # ValueError for an unknown name
        self.height, self.width = int(height), int(width)
        self.color_format = color_format
        self.compression = compression
        self.jpeg_quality = int(jpeg_quality)
        self.depth_unit_m = float(depth_unit_m)
        self.key = (self.height, self.width, color_format, compression, self.jpeg_quality, self.depth_unit_m)

    def encode(self, depth_m: np.ndarray, labels: np.ndarray, color: np.ndarray | None, source_index: int,
               timestamp: float, status: Status | int = Status.UNREVIEWED, *, where: Path | str = "frame",
               jpeg_pool=None, wait_jpeg: bool = True, color_i420: np.ndarray | None = None,
               color_jpeg: bytes | None = None) -> EncodedFrame:
        """Check and encode one frame (arguments as :meth:`ShardWriter.append`); ShardError naming
        ``where`` on bad input. With ``jpeg_pool`` (an Executor) the JPEG runs beside the deflate;
        with ``wait_jpeg=False`` too the frame carries the pending Future and the caller's thread
        moves on (``append_encoded`` waits for it). ``color_i420``: the decoder's planes that
        ``color`` was converted from (see :func:`encode_jpeg_i420`), encoded instead of ``color``.
        ``color_jpeg``: JPEG bytes whose decode is ``color`` (the recording's own), stored as they
        are instead of encoding again."""
        h, w = self.height, self.width
        depth_m = np.asarray(depth_m)
        labels = np.asarray(labels)
        if depth_m.shape != (h, w):
            raise ShardError(where, f"frame {source_index}: depth shape {depth_m.shape} != {(h, w)}")
        if labels.shape != (h, w):
            raise ShardError(where, f"frame {source_index}: labels shape {labels.shape} != {(h, w)}")
        if labels.dtype != np.uint8:
            raise ShardError(where, f"frame {source_index}: labels dtype {labels.dtype}, expected uint8")
        if labels.max(initial=0) > 2:
            raise ShardError(where, f"frame {source_index}: label values must be 0, 1 or 2")
        if self.color_format == "jpeg" and color is None and color_i420 is not None \
                and color_i420.shape == (h * 3 // 2, w) and color_i420.dtype == np.uint8:
            pass  # encoded from the planes alone
        elif self.color_format != "none":
            color = np.asarray(color) if color is not None else None
            if color is None or color.shape != (h, w, 3) or color.dtype != np.uint8:
                got = None if color is None else f"{color.shape} {color.dtype}"
                raise ShardError(where, f"frame {source_index}: colour must be {(h, w, 3)} uint8, got {got}")
        else:
            color = None
        code = int(Status.parse(status))
        jpeg = None
        from_source = self.color_format == "jpeg" and color_jpeg is not None and color_jpeg[:2] == b"\xff\xd8"
        if self.color_format == "jpeg" and not from_source:
            if color_i420 is not None and color_i420.shape != (h * 3 // 2, w):
                color_i420 = None
            jpeg = jpeg_pool.submit(_encode_review_jpeg, color, color_i420, self.jpeg_quality) \
                if jpeg_pool is not None else None
        raw = depth_m if depth_m.dtype == np.uint16 else depth_to_raw(depth_m, self.depth_unit_m)
        if self.compression in DIRECT_COMPRESSIONS:
            raw_b = np.ascontiguousarray(raw).data
            lab_b = np.ascontiguousarray(labels).data
            if self.compression == "deflate":
                d_chunk, l_chunk = _deflate(raw_b), _deflate(lab_b)
            else:
                d_chunk, l_chunk = bytes(raw_b), bytes(lab_b)
        else:
            d_chunk, l_chunk = raw, labels
        if from_source:
            color = np.frombuffer(color_jpeg, np.uint8)
        elif self.color_format == "jpeg":
            if jpeg is None:
                color = _encode_review_jpeg(color, color_i420, self.jpeg_quality)
            else:
                color = jpeg.result() if wait_jpeg else jpeg
        return EncodedFrame(d_chunk, l_chunk, color, int(source_index), float(timestamp), code, self.key,
                            from_source)


class ShardWriter:
    """Append frames to a new shard; a context manager.

    Writes ``<path>.partial`` and, on :meth:`close`, marks it complete and renames it to
    ``<path>``. An exception inside ``with`` discards the partial file and leaves ``<path>``
    untouched. An existing ``<path>`` is refused unless ``overwrite=True``.

    ``color_format``: ``"jpeg"`` (default; JPEG bytes at ``jpeg_quality``), ``"raw"``
    (lossless HxWx3) or ``"none"`` (no colour; such shards cannot be reviewed).
    ``compression``: one of :data:`COMPRESSIONS` for depth, labels and raw colour.
    """

    def __init__(self, path: str | os.PathLike, meta: ShardMeta, *, color_format: str = "jpeg",
                 compression: str = DEFAULT_COMPRESSION, jpeg_quality: int = DEFAULT_JPEG_QUALITY,
                 overwrite: bool = False):
        self.path = Path(path)
        self.meta = meta
        if color_format not in COLOR_FORMATS:
            raise ValueError(f"unknown color_format {color_format!r} (choose from {', '.join(COLOR_FORMATS)})")
        self.color_format = color_format
        self.compression = compression
        self.jpeg_quality = int(jpeg_quality)
        filt = _filter_kwargs(compression)
        if self.path.exists() and not overwrite:
            raise ShardError(self.path, "shard already exists (pass --force to overwrite)")
        if meta.height <= 0 or meta.width <= 0:
            raise ShardError(self.path, f"invalid frame size {meta.width}x{meta.height}")
        if (meta.intrinsics.width, meta.intrinsics.height) != (meta.width, meta.height):
            raise ShardError(self.path, f"intrinsics are for {meta.intrinsics.width}x{meta.intrinsics.height} but "
                                        f"frames are {meta.width}x{meta.height}; rescale them (Intrinsics.resized)")
        if not meta.depth_unit_m > 0:
            raise ShardError(self.path, f"depth_unit_m must be positive, got {meta.depth_unit_m}")
        self.tmp_path = partial_path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A stale .partial is the remains of a killed writer: it is never valid, so replace it.
        self.tmp_path.unlink(missing_ok=True)
        self.n_frames = 0
        self._cap = 0
        self._closed = False
        # Per-frame scalars are kept in memory and written once in close(): three fewer HDF5
        # calls per frame, and nothing is lost, since an unclosed shard is discarded anyway.
        self._meta_rows: list[tuple[int, int, float]] = []
        # JPEG buffers are written _COLOR_BATCH at a time: one vlen write per frame costs
        # ~0.14 ms of Python/HDF5 time with the GIL held, a batched one ~0.03 ms (measured)
        self._color_rows: list = []
        self._color_at = 0
        self._n_source_jpeg = 0  # frames whose JPEG is the recording's own (attr of `color`)
        self._pool = None
        self._flusher: _Flusher | None = None  # syncs the partial file while it is written
        self._wb_bytes = 0
        self.encoder = FrameEncoder(meta.height, meta.width, color_format=color_format, compression=compression,
                                    jpeg_quality=self.jpeg_quality, depth_unit_m=meta.depth_unit_m)
        h, w = meta.height, meta.width
        f = h5py.File(self.tmp_path, "w")
        self._f = f
        try:
            f.attrs["schema"] = SCHEMA
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["complete"] = 0
            f.attrs["color_format"] = color_format
            f.attrs["compression"] = compression
            for k, v in meta.to_attrs().items():
                f.attrs[k] = v
            self._depth = f.create_dataset("depth", (0, h, w), np.uint16, maxshape=(None, h, w),
                                           chunks=(1, h, w), **filt)
            self._depth.attrs["depth_unit_m"] = float(meta.depth_unit_m)
            self._labels = f.create_dataset("labels", (0, h, w), np.uint8, maxshape=(None, h, w),
                                            chunks=(1, h, w), **filt)
            self._labels.attrs["classes"] = json.dumps(list(CLASS_NAMES))
            self._color = None
            if color_format == "jpeg":
                self._color = f.create_dataset("color", (0,), h5py.vlen_dtype(np.uint8), maxshape=(None,),
                                               chunks=(1,))
                self._color.attrs["jpeg_quality"] = self.jpeg_quality
            elif color_format == "raw":
                self._color = f.create_dataset("color", (0, h, w, 3), np.uint8, maxshape=(None, h, w, 3),
                                               chunks=(1, h, w, 3), **filt)
            if self._color is not None:
                self._color.attrs["format"] = color_format
                self._color.attrs["channels"] = "RGB"
            self._status = f.create_dataset("status", (0,), np.uint8, maxshape=(None,), chunks=(4096,))
            self._status.attrs["codes"] = json.dumps({s.label: int(s) for s in Status})
            self._source_index = f.create_dataset("source_index", (0,), np.int64, maxshape=(None,),
                                                  chunks=(4096,))
            self._timestamp = f.create_dataset("timestamp", (0,), np.float64, maxshape=(None,),
                                               chunks=(4096,))
            self._timestamp.attrs["unit"] = "s"
            if _BACKGROUND_SYNC:
                self._flusher = _Flusher(os.open(self.tmp_path, os.O_RDONLY))
        except BaseException:
            self._discard()
            raise

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._discard()

    def _grow(self, n: int) -> None:
        cap = max(_GROW_MIN, self._cap * 2, n)
        for d in (self._depth, self._labels, self._color):
            if d is not None:
                d.resize(cap, axis=0)
        self._cap = cap

    def append(self, depth_m: np.ndarray, labels: np.ndarray, color: np.ndarray | None,
               source_index: int, timestamp: float, status: Status | int = Status.UNREVIEWED) -> None:
        """Append one frame.

        ``depth_m``: HxW float32 metres, NaN invalid (or uint16 already in ``depth_unit_m``
        steps, 0 invalid, stored as-is); ``labels``: HxW uint8 in {0,1,2}; ``color``: HxWx3 uint8
        RGB (ignored, may be None, when ``color_format="none"``); ``source_index``: frame index
        in the source recording; ``timestamp``: seconds.
        """
        if self._closed:
            raise ShardError(self.path, "append after close")
        self._check_source_index(source_index)
        if self._pool is None and self.color_format == "jpeg":
            from concurrent.futures import ThreadPoolExecutor

            # OpenCV releases the GIL while encoding, so the JPEG overlaps the depth/label
            # compression (about 1 ms of 2-3 ms per 640x480 frame).
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="shard-jpeg")
        self.append_encoded(self.encoder.encode(depth_m, labels, color, source_index, timestamp, status,
                                                where=self.path, jpeg_pool=self._pool))

    def append_encoded(self, frame: EncodedFrame) -> None:
        """Append a frame made by ``self.encoder.encode`` (possibly on another thread): only the
        HDF5 writes happen here, so this is cheap; call it from one thread at a time."""
        if self._closed:
            raise ShardError(self.path, "append after close")
        if frame.key != self.encoder.key:
            raise ShardError(self.path, f"frame {frame.source_index} was encoded for {frame.key}, "
                                        f"this shard needs {self.encoder.key}")
        self._check_source_index(frame.source_index)
        i = self.n_frames
        if i >= self._cap:
            self._grow(i + 1)
        if self.compression in DIRECT_COMPRESSIONS:
            self._depth.id.write_direct_chunk((i, 0, 0), frame.depth)
            self._labels.id.write_direct_chunk((i, 0, 0), frame.labels)
        else:
            self._depth[i] = frame.depth
            self._labels[i] = frame.labels
        if self._color is not None:
            if self.color_format == "jpeg":
                self._color_rows.append(frame.color)
                if len(self._color_rows) >= _COLOR_BATCH:
                    self._flush_color()
            else:
                self._color[i] = frame.color
        self._meta_rows.append((frame.status, frame.source_index, frame.timestamp))
        self._n_source_jpeg += frame.color_from_source
        self.n_frames = i + 1
        if self._flusher is not None:
            # The disk takes the shard while frames are still coming (as RocksDB's
            # bytes_per_sync does), so close() does not wait for all of it at the end
            self._wb_bytes += sum(x.nbytes if isinstance(x, np.ndarray) else len(x) if isinstance(x, bytes) else 0
                                  for x in (frame.depth, frame.labels, frame.color))
            if self._wb_bytes >= _WRITEBACK_BYTES:
                self._wb_bytes = 0
                self._flusher.request()

    def _flush_color(self) -> None:
        rows = self._color_rows
        if not rows:
            return
        data = [c.result() if isinstance(c, Future) else c for c in rows]
        i0 = self._color_at
        if len({len(c) for c in data}) == 1:
            # h5py turns equal-length rows into a 2-D array it cannot broadcast: row by row
            for j, c in enumerate(data):
                self._color[i0 + j] = c
        else:
            batch = np.empty(len(data), dtype=object)
            for j, c in enumerate(data):
                batch[j] = c
            self._color[i0:i0 + len(data)] = batch
        self._color_at = i0 + len(rows)
        self._color_rows = []

    def _check_source_index(self, source_index: int) -> None:
        lo, hi = self.meta.source_frame_range
        if (lo, hi) != (0, 0) and not lo <= int(source_index) < hi:
            raise ShardError(self.path, f"frame {source_index} is outside this segment's source_frame_range "
                                        f"[{lo}, {hi})")

    def close(self) -> Path:
        """Trim, mark complete, fsync and rename to the final path; returns that path."""
        if self._closed:
            return self.path
        self._finish()
        self._commit()
        return self.path

    def update_meta(self, **changes) -> None:
        """Replace fields of this shard's :class:`ShardMeta` (its root attributes) before it is
        closed, e.g. ``source_sha256`` once a hash running beside the writer is done."""
        if self._closed:
            raise ShardError(self.path, "update_meta after close")
        self.meta = replace(self.meta, **changes)
        attrs = self.meta.to_attrs()
        for k in changes:
            self._f.attrs[k] = attrs[k]

    def close_async(self, executor) -> Future:
        """:meth:`close`, with the fsync and the rename run on ``executor`` (a
        ``concurrent.futures`` executor): the HDF5 file is complete and closed when this returns;
        the returned Future's result is the final path, which exists from then on. Lets a writer
        start the next shard while the disk finishes this one; a failed commit removes the partial
        file and raises from ``result()``."""
        if self._closed:
            done: Future = Future()
            done.set_result(self.path)
            return done
        self._finish()
        return executor.submit(self._commit)

    def _commit(self) -> Path:
        try:
            with open(self.tmp_path, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(self.tmp_path, self.path)
            _fsync_dir(self.path.parent)
        except BaseException:
            self.tmp_path.unlink(missing_ok=True)
            raise
        return self.path

    def _finish(self) -> None:
        """Trim, mark complete and close the HDF5 file (still under the partial name)."""
        try:
            n = self.n_frames
            if self._color is not None and self.color_format == "jpeg":
                self._flush_color()
                self._color.attrs["n_source_jpeg"] = self._n_source_jpeg
            for d in (self._depth, self._labels, self._color):
                if d is not None:
                    d.resize(n, axis=0)
            if n:
                rows = self._meta_rows
                for d, col, dtype in ((self._status, 0, np.uint8), (self._source_index, 1, np.int64),
                                      (self._timestamp, 2, np.float64)):
                    d.resize(n, axis=0)
                    d[:] = np.array([r[col] for r in rows], dtype=dtype)
                si = np.array([r[1] for r in rows], dtype=np.int64)
                if tuple(self.meta.source_frame_range) == (0, 0):  # not given: the frames' own range
                    self._f.attrs["source_frame_range"] = np.array([int(si.min()), int(si.max()) + 1])
            self._shutdown_pool()
            self._stop_flusher()
            self._f.attrs["n_frames"] = n
            self._f.attrs["complete"] = 1
            self._f.flush()
            self._f.close()
        except BaseException:
            self._discard()
            raise
        self._closed = True

    def _shutdown_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _stop_flusher(self) -> None:
        if self._flusher is not None:
            self._flusher.stop()
            self._flusher = None

    def _discard(self) -> None:
        """Close and delete the partial file (never touches the final path)."""
        self._closed = True
        self._shutdown_pool()
        self._stop_flusher()
        with contextlib.suppress(Exception):
            self._f.close()
        self.tmp_path.unlink(missing_ok=True)


def _fsync_dir(directory: Path) -> None:
    # Makes the rename itself durable: after a power cut the shard has its final name or none.
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _depth_from_raw(raw: np.ndarray, unit_m: float) -> np.ndarray:
    d = raw.astype(np.float32) * np.float32(unit_m)
    d[raw == 0] = np.nan
    return d


class Shard:
    """Read access to one complete shard (``open_shard``); ``mode="r+"`` allows review edits.

    The HDF5 file is opened lazily on first access and reopened in a new process, so a Shard
    can be pickled into DataLoader workers (it travels as its path).
    """

    def __init__(self, path: str | os.PathLike, mode: str = "r"):
        if mode not in ("r", "r+"):
            raise ValueError(f"mode must be 'r' or 'r+', got {mode!r}")
        self.path = Path(path)
        self.mode = mode
        self._f: h5py.File | None = None
        self._pid = None
        self._status_cache: np.ndarray | None = None
        f = self._file()
        try:
            self.meta = ShardMeta.from_attrs(f.attrs)
        except (KeyError, ValueError, TypeError) as e:
            self.close()
            raise ShardError(self.path, f"malformed shard metadata ({type(e).__name__}: {e})") from None
        self.n_frames = int(f["depth"].shape[0])
        self.height, self.width = (int(v) for v in f["depth"].shape[1:])
        self.depth_unit_m = float(f["depth"].attrs.get("depth_unit_m", self.meta.depth_unit_m))
        self.color_format = _str(f.attrs.get("color_format", "jpeg"))
        self._source_index = f["source_index"][:]
        self._timestamps = f["timestamp"][:]
        if mode == "r":
            # Lazy: many shards may be listed at once; data access reopens the file.
            self.close()

    # -- file handle ---------------------------------------------------------------------------
    def _file(self) -> h5py.File:
        if self._f is None or self._pid != os.getpid():
            self._f = _open_checked(self.path, self.mode)
            self._pid = os.getpid()
        return self._f

    def close(self) -> None:
        """Close the HDF5 handle (it reopens on the next access)."""
        if self._f is not None and self._pid == os.getpid():
            with contextlib.suppress(Exception):
                self._f.close()
        self._f = None

    def __enter__(self) -> "Shard":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_f"] = None
        state["_pid"] = None
        return state

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        return f"Shard({str(self.path)!r}, n_frames={self.n_frames}, {self.width}x{self.height})"

    def _check(self, i: int) -> int:
        i = int(i)
        if not -self.n_frames <= i < self.n_frames:
            raise IndexError(f"{self.path}: frame {i} out of range (n_frames={self.n_frames})")
        return i % self.n_frames

    # -- per-frame data ------------------------------------------------------------------------
    def _read(self, name: str, i: int) -> np.ndarray:
        i = self._check(i)
        try:
            return self._file()[name][i]
        except OSError as e:
            # A damaged chunk affects only its frame; say which one instead of a raw HDF5 trace.
            raise ShardError(self.path, f"frame {i}: '{name}' data unreadable ({' '.join(str(e).split())[:100]})") \
                from None

    def depth_raw(self, i: int) -> np.ndarray:
        """Frame ``i`` depth as stored: HxW uint16 in ``depth_unit_m`` steps, 0 invalid."""
        return self._read("depth", i)

    def depth(self, i: int) -> np.ndarray:
        """Frame ``i`` depth: HxW float32 metres, NaN invalid."""
        return _depth_from_raw(self.depth_raw(i), self.depth_unit_m)

    def labels(self, i: int) -> np.ndarray:
        """Frame ``i`` labels: HxW uint8 (0 background, 1 left, 2 right)."""
        return self._read("labels", i)

    def color(self, i: int) -> np.ndarray:
        """Frame ``i`` colour: HxWx3 uint8 RGB."""
        if "color" not in self._file():
            raise ShardError(self.path, "shard has no colour images (written with color_format=none)")
        data = self._read("color", i)
        if self.color_format == "jpeg":
            try:
                return decode_jpeg(data)
            except ValueError:
                raise ShardError(self.path, f"frame {i}: colour JPEG is corrupt") from None
        return data

    @property
    def has_color(self) -> bool:
        return self.color_format != "none"

    @property
    def status(self) -> np.ndarray:
        """(n,) uint8 review status codes (see :class:`Status`); a copy."""
        if self._status_cache is None:
            self._status_cache = self._file()["status"][:]
        return self._status_cache.copy()

    @property
    def source_index(self) -> np.ndarray:
        """(n,) int64 frame indices in the source recording."""
        return self._source_index.copy()

    @property
    def timestamps(self) -> np.ndarray:
        """(n,) float64 frame timestamps, seconds."""
        return self._timestamps.copy()

    def status_counts(self) -> dict[str, int]:
        """Frames per status name, all four names present."""
        counts = np.bincount(self.status, minlength=len(Status))
        return {s.label: int(counts[int(s)]) for s in Status}

    def frames_with_status(self, statuses: Iterable[Status | int | str] | Status | int | str) -> np.ndarray:
        """Indices (int64, ascending) of frames whose status is one of ``statuses``."""
        if isinstance(statuses, (str, int, Status)):
            statuses = [statuses]
        codes = [int(Status.parse(s)) for s in statuses]
        return np.flatnonzero(np.isin(self.status, codes)).astype(np.int64)

    # -- review edits (persist immediately) ----------------------------------------------------
    def _writable(self) -> h5py.File:
        if self.mode != "r+":
            raise ShardError(self.path, "shard opened read-only; open with mode='r+' to edit")
        return self._file()

    def set_status(self, i: int, status: Status | int | str) -> None:
        """Set frame ``i``'s review status and flush to disk."""
        f = self._writable()
        i = self._check(i)
        code = int(Status.parse(status))
        f["status"][i] = code
        f.flush()
        if self._status_cache is not None:
            self._status_cache[i] = code

    def set_labels(self, i: int, labels: np.ndarray) -> None:
        """Replace frame ``i``'s labels (HxW uint8 in {0,1,2}), mark it EDITED, flush to disk."""
        f = self._writable()
        i = self._check(i)
        labels = np.asarray(labels)
        if labels.shape != (self.height, self.width) or labels.dtype != np.uint8:
            raise ShardError(self.path, f"frame {i}: labels must be {(self.height, self.width)} uint8, "
                                        f"got {labels.shape} {labels.dtype}")
        if labels.max(initial=0) > 2:
            raise ShardError(self.path, f"frame {i}: label values must be 0, 1 or 2")
        f["labels"][i] = labels
        f["status"][i] = int(Status.EDITED)
        f.flush()
        if self._status_cache is not None:
            self._status_cache[i] = int(Status.EDITED)

    def label_counts(self) -> np.ndarray:
        """(n, 3) int64 pixel counts of background/left/right per frame (one chunk at a time)."""
        out = np.zeros((self.n_frames, 3), dtype=np.int64)
        for i in range(self.n_frames):
            out[i] = np.bincount(self.labels(i).ravel(), minlength=3)[:3]
        return out


def _str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _open_h5(path: Path, mode: str) -> h5py.File:
    if not path.exists():
        raise ShardError(path, "no such shard file")
    try:
        return h5py.File(path, mode)
    except OSError as e:
        text = " ".join(str(e).split())
        if "lock" in text:
            raise ShardError(path, "locked: another process (a writer or reviewer) has it open") from None
        if "already open" in text:
            raise ShardError(path, "already open in this process in another mode; close it first") from None
        raise ShardError(path, f"not a readable HDF5 file ({text[:120]})") from None


def _header_problems(f: h5py.File) -> list[str]:
    a = f.attrs
    schema = _str(a.get("schema", ""))
    if schema != SCHEMA:
        return [f"wrong schema {schema!r} (expected {SCHEMA!r})" if schema else "no 'schema' attribute: "
                "not a glovelabel segmentation shard"]
    version = a.get("schema_version")
    if version is None or int(version) != SCHEMA_VERSION:
        return [f"unsupported schema_version {version} (this tool reads {SCHEMA_VERSION})"]
    if int(a.get("complete", 0)) != 1:
        return ["incomplete shard (writer did not finish; 'complete' attribute is not 1)"]
    return []


def _open_checked(path: Path, mode: str) -> h5py.File:
    f = _open_h5(path, mode)
    problems = _header_problems(f)
    if not problems:
        missing = [d for d in ("depth", "labels", "status", "source_index", "timestamp") if d not in f]
        if missing:
            problems = [f"missing dataset(s) {', '.join(missing)}"]
    if problems:
        f.close()
        raise ShardError(path, problems[0])
    return f


def open_shard(path: str | os.PathLike, mode: str = "r") -> Shard:
    """Open a complete shard for reading (``"r"``) or review edits (``"r+"``).

    Raises :class:`ShardError` naming the file if it is missing, not HDF5, of another schema or
    version, or incomplete.
    """
    return Shard(path, mode)


def validate_shard(path: str | os.PathLike, *, check_data: bool = True) -> list[str]:
    """Problems found in a shard ([] = valid).

    Checks schema name and version, the completeness marker, metadata, dataset presence,
    shapes, dtypes and one-frame chunking, status codes, JPEG markers and, unless
    ``check_data=False``, that every depth and label chunk decompresses and labels are in {0,1,2}.
    """
    path = Path(path)
    try:
        f = _open_h5(path, "r")
    except ShardError as e:
        return [e.message]
    with f:
        problems = _header_problems(f)
        if problems:
            return problems
        try:
            meta = ShardMeta.from_attrs(f.attrs)
        except (KeyError, ValueError, TypeError) as e:
            return [f"malformed metadata ({type(e).__name__}: {e})"]
        h, w = meta.height, meta.width
        if (meta.intrinsics.width, meta.intrinsics.height) != (w, h):
            problems.append(f"intrinsics are for {meta.intrinsics.width}x{meta.intrinsics.height} "
                            f"but frames are {w}x{h}")
        if not meta.depth_unit_m > 0:
            problems.append(f"depth_unit_m must be positive, got {meta.depth_unit_m}")
        lo, hi = meta.depth_range_m
        if not 0 <= lo < hi:
            problems.append(f"depth_range_m {meta.depth_range_m} is not an increasing range")
        n = None
        expect = {"depth": (np.uint16, (h, w)), "labels": (np.uint8, (h, w))}
        for name, (dtype, shape) in expect.items():
            if name not in f:
                problems.append(f"missing dataset '{name}'")
                continue
            d = f[name]
            if not isinstance(d, h5py.Dataset):
                problems.append(f"'{name}' is not a dataset")
                continue
            if d.dtype != dtype:
                problems.append(f"'{name}' has dtype {d.dtype}, expected {np.dtype(dtype)}")
            if d.ndim != 3 or d.shape[1:] != shape:
                problems.append(f"'{name}' has shape {d.shape}, expected (N, {h}, {w})")
            elif d.chunks != (1, h, w):
                problems.append(f"'{name}' chunks {d.chunks}, expected one frame per chunk (1, {h}, {w})")
            n = d.shape[0] if n is None else n
            if d.shape[0] != n:
                problems.append(f"'{name}' has {d.shape[0]} frames, 'depth' has {n}")
        if n is None:
            return problems
        if "depth" in f and "depth_unit_m" not in f["depth"].attrs:
            problems.append("'depth' lacks the depth_unit_m attribute")
        n_attr = f.attrs.get("n_frames")
        if n_attr is not None and int(n_attr) != n:
            problems.append(f"n_frames attribute {int(n_attr)} != {n} stored frames")
        for name, dtype in (("status", np.uint8), ("source_index", np.int64), ("timestamp", np.float64)):
            if name not in f:
                problems.append(f"missing dataset '{name}'")
                continue
            d = f[name]
            if d.dtype != dtype or d.shape != (n,):
                problems.append(f"'{name}' is {d.shape} {d.dtype}, expected ({n},) {np.dtype(dtype)}")
        lo_s, hi_s = meta.source_frame_range
        if n and "source_index" in f and f["source_index"].shape == (n,):
            si = f["source_index"][:]
            if si.min() < lo_s or si.max() >= hi_s:
                problems.append(f"source_index spans [{si.min()}, {si.max()}] outside source_frame_range "
                                f"[{lo_s}, {hi_s})")
        if "status" in f and f["status"].shape == (n,):
            st = f["status"][:]
            bad = np.flatnonzero(st > max(Status))
            if bad.size:
                problems.append(f"{bad.size} frame(s) have unknown status codes (first: frame {bad[0]} "
                                f"code {st[bad[0]]})")
        problems += _color_problems(f, n, h, w)
        layout_ok = all(k in f and isinstance(f[k], h5py.Dataset) and f[k].shape == (n, h, w) and f[k].dtype == t
                        for k, t in (("depth", np.uint16), ("labels", np.uint8)))
        if check_data and layout_ok:
            ds, dd = f["labels"], f["depth"]
            buf = np.empty((h, w), dtype=np.uint8)
            dbuf = np.empty((h, w), dtype=np.uint16)
            bad_frames, unreadable = [], {"label": [], "depth": []}
            for i in range(n):
                try:
                    dd.read_direct(dbuf, np.s_[i])
                except OSError:
                    unreadable["depth"].append(i)
                try:
                    ds.read_direct(buf, np.s_[i])
                except OSError:
                    unreadable["label"].append(i)
                    continue
                if buf.max(initial=0) > 2:
                    bad_frames.append(i)
            for what, idx in unreadable.items():
                if idx:
                    problems.append(f"{len(idx)} {what} chunk(s) unreadable (first: frame {idx[0]})")
            if bad_frames:
                problems.append(f"{len(bad_frames)} frame(s) have label values outside {{0,1,2}} "
                                f"(first: frame {bad_frames[0]})")
    return problems


def _color_problems(f: h5py.File, n: int, h: int, w: int) -> list[str]:
    fmt = _str(f.attrs.get("color_format", ""))
    if fmt not in COLOR_FORMATS:
        return [f"unknown color_format attribute {fmt!r}"]
    if fmt == "none":
        return ["'color' dataset present but color_format is none"] if "color" in f else []
    if "color" not in f:
        return [f"missing dataset 'color' (color_format {fmt})"]
    d = f["color"]
    if fmt == "raw":
        if d.dtype != np.uint8 or d.shape != (n, h, w, 3):
            return [f"'color' is {d.shape} {d.dtype}, expected ({n}, {h}, {w}, 3) uint8"]
        if d.chunks != (1, h, w, 3):
            return [f"'color' chunks {d.chunks}, expected one frame per chunk (1, {h}, {w}, 3)"]
        return []
    base = h5py.check_vlen_dtype(d.dtype)
    if base is None or np.dtype(base) != np.uint8 or d.shape != (n,):
        return [f"'color' is {d.shape} {d.dtype}, expected ({n},) variable-length uint8 JPEG bytes"]
    if d.chunks != (1,):
        return [f"'color' chunks {d.chunks}, expected one frame per chunk (1,)"]
    bad = [i for i in range(n) if not _is_jpeg(d[i])]
    if bad:
        return [f"{len(bad)} colour image(s) are not JPEG data (first: frame {bad[0]})"]
    return []


def _is_jpeg(b: np.ndarray) -> bool:
    # SOI marker at the start, EOI at the end: catches empty and truncated entries cheaply.
    return b.size >= 4 and b[0] == 0xFF and b[1] == 0xD8 and b[-2] == 0xFF and b[-1] == 0xD9
