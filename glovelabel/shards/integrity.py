"""Checksums and pins of a shard: what lets ``glovelabel validate`` tell a shard that is whole
from one that merely opens.

* **Per-chunk CRC-32** (dataset ``crc32``, one row per frame, columns :data:`CRC_COLUMNS`):
  the CRC of each chunk exactly as stored (the writer's own deflate chunks of ``depth`` and
  ``labels``, each colour JPEG). Datasets whose chunks HDF5's filter pipeline makes (``lzf``,
  ``gzip-N``, raw colour) carry HDF5's Fletcher-32 filter instead, which HDF5 checks on every
  read; their column is 0 and not listed in the dataset's ``covers`` attribute.
* **Meta digest** (root attribute ``meta_sha256``): SHA-256 of the attributes a shard's data
  depends on and that review never changes (:data:`PINNED_META`), so an altered intrinsics or
  depth unit is caught.
* **Pin** (:func:`shard_pin`): what the run record and the manifest remember of each shard
  (frame count, source range, meta digest, digest of the source frame indices). Review edits
  labels and statuses only, so a reviewed shard still matches its pin.

CRC-32 through ISA-L (``isal_zlib.crc32``: the zlib polynomial, several GB/s, GIL released).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
from isal import isal_zlib

from glovelabel.shards.schema import attr_str

#: columns of the ``crc32`` dataset
CRC_COLUMNS = ("depth", "labels", "color")
CRC_DATASET = "crc32"
#: root attributes the meta digest covers: what the pixels mean, where they came from, how they
#: were made. Not ``created`` / ``tool_version`` (a rewrite by review may change them).
PINNED_META = ("schema", "recording_id", "subject_id", "source_file", "source_sha256", "intrinsics",
               "depth_unit_m", "depth_range_m", "colour_model", "params", "height", "width", "segment_index",
               "source_frame_range", "color_format")


def crc32(data) -> int:
    """CRC-32 (zlib polynomial) of bytes, a memoryview or a uint8 array."""
    if isinstance(data, np.ndarray):
        data = np.ascontiguousarray(data).data
    return int(isal_zlib.crc32(data)) & 0xFFFFFFFF


def _attr_json(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray):
        return [x.item() for x in v.ravel()]
    if isinstance(v, np.generic):
        return v.item()
    return v


def meta_digest(attrs) -> str:
    """SHA-256 (hex) of the :data:`PINNED_META` root attributes in ``attrs`` (an h5py
    AttributeManager or a dict of the same values); a missing one counts as null."""
    doc = {k: _attr_json(attrs[k]) if k in attrs else None for k in PINNED_META}
    # float attributes as their repr: exact, and the same for h5py's float64 and Python's float
    text = json.dumps(doc, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def index_digest(source_index: np.ndarray) -> str:
    """SHA-256 (hex) of the source frame indices as little-endian int64."""
    return hashlib.sha256(np.asarray(source_index, dtype="<i8").tobytes()).hexdigest()


def shard_pin(path: str | Path, f: h5py.File | None = None) -> dict:
    """What a run record or manifest keeps of shard ``path`` (an open file ``f`` of it may be
    given): ``n_frames``, ``source_frame_range``, ``meta_sha256``, ``source_index_sha256``."""
    own = f is None
    f = h5py.File(path, "r") if own else f
    try:
        si = f["source_index"][:] if "source_index" in f else np.zeros(0, np.int64)
        return {"n_frames": int(f["depth"].shape[0]) if "depth" in f else 0,
                "source_frame_range": [int(v) for v in np.asarray(f.attrs.get("source_frame_range", [0, 0])).ravel()],
                "meta_sha256": attr_str(f.attrs.get("meta_sha256", "")) or meta_digest(f.attrs),
                "source_index_sha256": index_digest(si)}
    finally:
        if own:
            f.close()


def pin_problems(pin: dict, expected: dict, where: str) -> list[str]:
    """How shard pin ``pin`` differs from ``expected`` (one recorded by ``where``: the run
    record or the manifest), one line per field; [] when they agree."""
    names = {"n_frames": "frame count", "source_frame_range": "source frame range",
             "meta_sha256": "metadata (intrinsics, depth unit, source, parameters)",
             "source_index_sha256": "source frame indices"}
    out = []
    for k, what in names.items():
        if k in expected and expected[k] != pin.get(k):
            shown = f" ({pin.get(k)} here, {expected[k]} there)" if k in ("n_frames", "source_frame_range") else ""
            out.append(f"{what} differs from {where}{shown}")
    return out
