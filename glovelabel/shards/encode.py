"""Frame encoding for shards: checks one frame and makes its compressed chunks and JPEG, on any
thread, so that only the HDF5 writes stay on the writing thread (:mod:`glovelabel.shards.writer`)."""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from glovelabel.errors import ShardError
from glovelabel.shards.codecs import deflate, depth_to_raw, encode_review_jpeg, filter_kwargs
from glovelabel.shards.integrity import crc32
from glovelabel.shards.schema import (
    COLOR_FORMATS,
    DEFAULT_COMPRESSION,
    DEFAULT_JPEG_QUALITY,
    DIRECT_COMPRESSIONS,
    Status,
)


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
    #: CRC-32 of the ``depth`` / ``labels`` chunk bytes (direct compressions; None: the writer
    #: computes it, or HDF5's Fletcher-32 filter covers the chunk)
    depth_crc: int | None = None
    labels_crc: int | None = None
    #: the labeller's quality row of the frame (float32, glovelabel.quality.COLUMNS), or None
    quality: np.ndarray | None = None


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
        filter_kwargs(compression)  # ValueError for an unknown name
        self.height, self.width = int(height), int(width)
        self.color_format = color_format
        self.compression = compression
        self.jpeg_quality = int(jpeg_quality)
        self.depth_unit_m = float(depth_unit_m)
        self.key = (self.height, self.width, color_format, compression, self.jpeg_quality, self.depth_unit_m)

    def encode(self, depth_m: np.ndarray, labels: np.ndarray, color: np.ndarray | None, source_index: int,
               timestamp: float, status: Status | int = Status.UNREVIEWED, *, where: Path | str = "frame",
               jpeg_pool=None, wait_jpeg: bool = True, color_i420: np.ndarray | None = None,
               color_jpeg: bytes | None = None, quality: np.ndarray | None = None) -> EncodedFrame:
        """Check and encode one frame (arguments as :meth:`ShardWriter.append`); ShardError naming
        ``where`` on bad input. With ``jpeg_pool`` (an Executor) the JPEG runs beside the deflate;
        with ``wait_jpeg=False`` too the frame carries the pending Future and the caller's thread
        moves on (``append_encoded`` waits for it). ``color_i420``: the decoder's planes that
        ``color`` was converted from (see :func:`encode_jpeg_i420`), encoded instead of ``color``.
        ``color_jpeg``: JPEG bytes whose decode is ``color`` (the recording's own), stored as they
        are instead of encoding again. ``quality``: the frame's quality row, carried to the
        shard's ``quality`` dataset."""
        depth_m, labels = np.asarray(depth_m), np.asarray(labels)
        self._check_depth_labels(depth_m, labels, source_index, where)
        color = self._checked_color(color, color_i420, source_index, where)
        code = int(Status.parse(status))
        jpeg = None
        from_source = self.color_format == "jpeg" and color_jpeg is not None and color_jpeg[:2] == b"\xff\xd8"
        if self.color_format == "jpeg" and not from_source:
            if color_i420 is not None and color_i420.shape != (self.height * 3 // 2, self.width):
                color_i420 = None
            jpeg = jpeg_pool.submit(encode_review_jpeg, color, color_i420, self.jpeg_quality) \
                if jpeg_pool is not None else None
        d_chunk, l_chunk = self._chunks(depth_m, labels)
        crcs = (crc32(d_chunk), crc32(l_chunk)) if self.compression in DIRECT_COMPRESSIONS else (None, None)
        if from_source:
            color = np.frombuffer(color_jpeg, np.uint8)
        elif self.color_format == "jpeg":
            if jpeg is None:
                color = encode_review_jpeg(color, color_i420, self.jpeg_quality)
            else:
                color = jpeg.result() if wait_jpeg else jpeg
        return EncodedFrame(d_chunk, l_chunk, color, int(source_index), float(timestamp), code, self.key,
                            from_source, *crcs, quality=quality)

    def _check_depth_labels(self, depth_m: np.ndarray, labels: np.ndarray, source_index: int,
                            where: Path | str) -> None:
        h, w = self.height, self.width
        if depth_m.shape != (h, w):
            raise ShardError(where, f"frame {source_index}: depth shape {depth_m.shape} != {(h, w)}")
        if labels.shape != (h, w):
            raise ShardError(where, f"frame {source_index}: labels shape {labels.shape} != {(h, w)}")
        if labels.dtype != np.uint8:
            raise ShardError(where, f"frame {source_index}: labels dtype {labels.dtype}, expected uint8")
        if labels.max(initial=0) > 2:
            raise ShardError(where, f"frame {source_index}: label values must be 0, 1 or 2")

    def _checked_color(self, color, color_i420, source_index: int, where: Path | str) -> np.ndarray | None:
        """``color`` as an array (None when there is no colour to store, or the planes alone
        will be encoded); ShardError if the format needs colour and none usable is given."""
        h, w = self.height, self.width
        if self.color_format == "jpeg" and color is None and color_i420 is not None \
                and color_i420.shape == (h * 3 // 2, w) and color_i420.dtype == np.uint8:
            return None  # encoded from the planes alone
        if self.color_format == "none":
            return None
        color = np.asarray(color) if color is not None else None
        if color is None or color.shape != (h, w, 3) or color.dtype != np.uint8:
            got = None if color is None else f"{color.shape} {color.dtype}"
            raise ShardError(where, f"frame {source_index}: colour must be {(h, w, 3)} uint8, got {got}")
        return color

    def _chunks(self, depth_m: np.ndarray, labels: np.ndarray) -> tuple:
        """Depth and label chunks: compressed bytes for the direct compressions, else the arrays
        (uint16 depth steps, uint8 labels) for HDF5's filters."""
        raw = depth_m if depth_m.dtype == np.uint16 else depth_to_raw(depth_m, self.depth_unit_m)
        if self.compression not in DIRECT_COMPRESSIONS:
            return raw, labels
        raw_b = np.ascontiguousarray(raw).data
        lab_b = np.ascontiguousarray(labels).data
        if self.compression == "deflate":
            return deflate(raw_b), deflate(lab_b)
        return bytes(raw_b), bytes(lab_b)
