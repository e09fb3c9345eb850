"""Writing a new shard: :class:`ShardWriter` appends frames to ``<path>.partial`` and, on
close, marks it complete, makes it durable and renames it to ``<path>``; a killed writer
therefore leaves at most a ``*.partial`` file that readers refuse."""

from __future__ import annotations

import contextlib
import json
import os
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np

from glovelabel.errors import ShardError, os_error_reason
from glovelabel.shards.codecs import filter_kwargs
from glovelabel.shards.encode import EncodedFrame, FrameEncoder
from glovelabel.shards.flush import BACKGROUND_SYNC, Flusher, fsync_dir
from glovelabel.shards.integrity import CRC_COLUMNS, CRC_DATASET, crc32, meta_digest
from glovelabel.shards.schema import (
    CLASS_NAMES,
    COLOR_FORMATS,
    DEFAULT_COMPRESSION,
    DEFAULT_JPEG_QUALITY,
    DIRECT_COMPRESSIONS,
    SCHEMA,
    SCHEMA_VERSION,
    ShardMeta,
    Status,
    partial_path,
)

# Capacity grows geometrically so appends do not resize every dataset on every frame.
_GROW_MIN = 64
#: JPEG frames per vlen write: each h5py vlen write has a fixed cost with the GIL held, which a
#: batch pays once (see ShardWriter.append_encoded)
_COLOR_BATCH = 16
#: bytes appended to a shard between two background syncs (~40 frames at 640x480)
_WRITEBACK_BYTES = 4 << 20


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
        filt = filter_kwargs(compression)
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
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # A stale .partial is the remains of a killed writer: it is never valid, so replace it.
            self.tmp_path.unlink(missing_ok=True)
        except OSError as e:
            raise ShardError(self.path, f"cannot write here ({os_error_reason(e)})") from None
        self.n_frames = 0
        self._cap = 0
        self._closed = False
        # Per-frame scalars are kept in memory and written once in close(): three fewer HDF5
        # calls per frame, and nothing is lost, since an unclosed shard is discarded anyway.
        self._meta_rows: list[tuple[int, int, float]] = []
        self._crc_rows: list[list[int]] = []  # per frame: CRC-32 of the depth, labels, colour chunk
        self._quality_rows: list[np.ndarray | None] = []  # per frame: the labeller's quality row
        # JPEG buffers are written _COLOR_BATCH at a time (one vlen write per batch)
        self._color_rows: list = []
        self._color_at = 0
        self._n_source_jpeg = 0  # frames whose JPEG is the recording's own (attr of `color`)
        self._pool = None
        self._flusher: Flusher | None = None  # syncs the partial file while it is written
        self._wb_bytes = 0
        self.encoder = FrameEncoder(meta.height, meta.width, color_format=color_format, compression=compression,
                                    jpeg_quality=self.jpeg_quality, depth_unit_m=meta.depth_unit_m)
        try:
            self._f = h5py.File(self.tmp_path, "w")
        except OSError as e:
            self.tmp_path.unlink(missing_ok=True)
            raise ShardError(self.path, f"cannot create the shard ({os_error_reason(e)})") from None
        try:
            self._create_datasets(filt)
            if BACKGROUND_SYNC:
                self._flusher = Flusher(os.open(self.tmp_path, os.O_RDONLY))
        except BaseException as e:
            self._discard()
            if isinstance(e, OSError):
                raise self._write_error(e) from None
            raise

    def _write_error(self, e: OSError) -> ShardError:
        return ShardError(self.path, f"cannot write the shard ({os_error_reason(e)}); nothing was kept "
                                     f"under this name")

    def _create_datasets(self, filt: dict) -> None:
        """Root attributes and the empty, resizable datasets, one frame per chunk."""
        f, meta = self._f, self.meta
        h, w = meta.height, meta.width
        f.attrs["schema"] = SCHEMA
        # chunks that HDF5's filter pipeline makes carry its Fletcher-32 checksum; the writer's
        # own (direct) chunks get a CRC-32 in the crc32 dataset instead
        ffilt = {**filt, "fletcher32": True}
        direct = self.compression in DIRECT_COMPRESSIONS
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["complete"] = 0
        f.attrs["color_format"] = self.color_format
        f.attrs["compression"] = self.compression
        for k, v in meta.to_attrs().items():
            f.attrs[k] = v
        self._depth = f.create_dataset("depth", (0, h, w), np.uint16, maxshape=(None, h, w),
                                       chunks=(1, h, w), **(filt if direct else ffilt))
        self._depth.attrs["depth_unit_m"] = float(meta.depth_unit_m)
        self._labels = f.create_dataset("labels", (0, h, w), np.uint8, maxshape=(None, h, w),
                                        chunks=(1, h, w), **(filt if direct else ffilt))
        self._labels.attrs["classes"] = json.dumps(list(CLASS_NAMES))
        self._color = self._create_color(ffilt)
        self._crc = f.create_dataset(CRC_DATASET, (0, len(CRC_COLUMNS)), np.uint32, maxshape=(None, len(CRC_COLUMNS)),
                                     chunks=(4096, len(CRC_COLUMNS)))
        self._crc.attrs["columns"] = json.dumps(list(CRC_COLUMNS))
        covers = (["depth", "labels"] if direct else []) + (["color"] if self.color_format == "jpeg" else [])
        self._crc.attrs["covers"] = json.dumps(covers)
        self._crc.attrs["algorithm"] = "crc32 (zlib) of each chunk as stored"
        self._status = f.create_dataset("status", (0,), np.uint8, maxshape=(None,), chunks=(4096,))
        self._status.attrs["codes"] = json.dumps({s.label: int(s) for s in Status})
        self._source_index = f.create_dataset("source_index", (0,), np.int64, maxshape=(None,),
                                              chunks=(4096,))
        self._timestamp = f.create_dataset("timestamp", (0,), np.float64, maxshape=(None,),
                                           chunks=(4096,))
        self._timestamp.attrs["unit"] = "s"

    def _create_color(self, filt: dict) -> h5py.Dataset | None:
        h, w = self.meta.height, self.meta.width
        if self.color_format == "jpeg":
            color = self._f.create_dataset("color", (0,), h5py.vlen_dtype(np.uint8), maxshape=(None,),
                                           chunks=(1,))
            color.attrs["jpeg_quality"] = self.jpeg_quality
        elif self.color_format == "raw":
            color = self._f.create_dataset("color", (0, h, w, 3), np.uint8, maxshape=(None, h, w, 3),
                                           chunks=(1, h, w, 3), **filt)
        else:
            return None
        color.attrs["format"] = self.color_format
        color.attrs["channels"] = "RGB"
        return color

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
            # OpenCV releases the GIL while encoding, so the JPEG overlaps the depth/label
            # compression.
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
        try:
            self._write_frame(i, frame)
        except OSError as e:
            raise self._write_error(e) from None
        self._meta_rows.append((frame.status, frame.source_index, frame.timestamp))
        self._quality_rows.append(frame.quality)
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

    def _write_frame(self, i: int, frame: EncodedFrame) -> None:
        if self.compression in DIRECT_COMPRESSIONS:
            self._depth.id.write_direct_chunk((i, 0, 0), frame.depth)
            self._labels.id.write_direct_chunk((i, 0, 0), frame.labels)
            self._crc_rows.append([frame.depth_crc if frame.depth_crc is not None else crc32(frame.depth),
                                   frame.labels_crc if frame.labels_crc is not None else crc32(frame.labels), 0])
        else:
            self._depth[i] = frame.depth
            self._labels[i] = frame.labels
            self._crc_rows.append([0, 0, 0])
        if self._color is not None:
            if self.color_format == "jpeg":
                self._color_rows.append(frame.color)
                if len(self._color_rows) >= _COLOR_BATCH:
                    self._flush_color()
            else:
                self._color[i] = frame.color

    def _flush_color(self) -> None:
        rows = self._color_rows
        if not rows:
            return
        data = [c.result() if isinstance(c, Future) else c for c in rows]
        i0 = self._color_at
        for j, c in enumerate(data):
            self._crc_rows[i0 + j][2] = crc32(c)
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
            fsync_dir(self.path.parent)
        except BaseException as e:
            self.tmp_path.unlink(missing_ok=True)
            if isinstance(e, OSError):
                raise self._write_error(e) from None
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
                self._crc.resize(n, axis=0)
                self._crc[:] = np.array(self._crc_rows, dtype=np.uint32).reshape(n, len(CRC_COLUMNS))
                self._write_quality()
            self._shutdown_pool()
            self._stop_flusher()
            self._f.attrs["n_frames"] = n
            self._f.attrs["meta_sha256"] = meta_digest(self._f.attrs)
            self._f.attrs["complete"] = 1
            self._f.flush()
            self._f.close()
        except BaseException as e:
            self._discard()
            if isinstance(e, OSError):
                raise self._write_error(e) from None
            raise
        self._closed = True

    def _write_quality(self) -> None:
        """The ``quality`` dataset (frames x glovelabel.quality.COLUMNS, float32; NaN rows for
        frames appended without one), when any frame came with a row. Shards without it (older
        ones, or written by tools) read as before (:meth:`Shard.quality` gives None)."""
        from glovelabel.quality import COLUMNS, DATASET

        if all(r is None for r in self._quality_rows):
            return
        rows = np.full((len(self._quality_rows), len(COLUMNS)), np.nan, np.float32)
        for i, r in enumerate(self._quality_rows):
            if r is not None:
                rows[i] = r
        d = self._f.create_dataset(DATASET, data=rows, chunks=(min(4096, len(rows)), len(COLUMNS)), fletcher32=True)
        d.attrs["columns"] = json.dumps(list(COLUMNS))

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
