"""Validating a shard file against the format (``glovelabel validate``): every problem found,
as one line each, instead of the first one that a reader would raise."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from glovelabel.errors import ShardError
from glovelabel.shards.codecs import is_jpeg
from glovelabel.shards.integrity import CRC_COLUMNS, CRC_DATASET, crc32, meta_digest
from glovelabel.shards.reader import header_problems, open_h5
from glovelabel.shards.schema import COLOR_FORMATS, ShardMeta, Status, attr_str

#: per-frame image datasets: dtype of each (shape N x H x W, one frame per chunk)
_FRAME_DATASETS = {"depth": np.uint16, "labels": np.uint8}
#: per-frame scalar datasets: dtype of each (shape N)
_SCALAR_DATASETS = {"status": np.uint8, "source_index": np.int64, "timestamp": np.float64}


def validate_shard(path: str | os.PathLike, *, check_data: bool = True) -> list[str]:
    """Problems found in a shard ([] = valid).

    Checks schema name and version, the completeness marker, metadata (and its digest),
    dataset presence, shapes, dtypes and one-frame chunking, status codes, that source frame
    indices strictly increase, each colour JPEG against its CRC-32 and, unless
    ``check_data=False``, every depth and label chunk against its CRC-32 (or HDF5's Fletcher-32),
    that it decompresses and that labels are in {0,1,2}. A set of shards (run record, manifest)
    is checked by :func:`glovelabel.shards.complete.set_problems`.
    """
    path = Path(path)
    try:
        f = open_h5(path, "r")
    except ShardError as e:
        return [e.message]
    with f:
        return _problems(f, check_data)


def _problems(f: h5py.File, check_data: bool) -> list[str]:
    problems = header_problems(f)
    if problems:
        return problems
    try:
        meta = ShardMeta.from_attrs(f.attrs)
    except (KeyError, ValueError, TypeError) as e:
        return [f"malformed metadata ({type(e).__name__}: {e})"]
    h, w = meta.height, meta.width
    problems = _meta_problems(meta) + _digest_problems(f)
    n, layout = _frame_layout_problems(f, h, w)
    problems += layout
    if n is None:
        return problems
    problems += _count_problems(f, n)
    problems += _scalar_problems(f, n)
    problems += _source_index_problems(f, n, meta.source_frame_range)
    problems += _status_problems(f, n)
    problems += _color_problems(f, n, h, w)
    crc, crc_problems = _crc_table(f, n)
    problems += crc_problems
    if crc is not None and "color" in crc:
        problems += _jpeg_crc_problems(f, n, crc["color"])
    if check_data and _frame_layout_ok(f, n, h, w):
        problems += _chunk_problems(f, n, h, w)
        if crc is not None:
            problems += _chunk_crc_problems(f, n, crc)
        problems += _raw_color_problems(f, n)
    return problems


def _digest_problems(f: h5py.File) -> list[str]:
    """The ``meta_sha256`` attribute against the root attributes it covers (version 2 on)."""
    if int(f.attrs.get("schema_version", 0)) < 2:
        return ["schema_version 1 shard: no checksums, so its data cannot be verified (ingest it again "
                "to get a version 2 shard)"]
    stored = attr_str(f.attrs.get("meta_sha256", ""))
    if not stored:
        return ["no meta_sha256 attribute (the metadata digest)"]
    if stored != meta_digest(f.attrs):
        return ["metadata was altered after writing: the root attributes (intrinsics, depth unit, source, "
                "parameters, ...) do not match meta_sha256"]
    return []


def _crc_table(f: h5py.File, n: int) -> tuple[dict | None, list[str]]:
    """{column name: (n,) uint32 CRCs} for the columns the ``crc32`` dataset covers, or None
    (version 1 shard: reported by _digest_problems); problems of the dataset itself."""
    if int(f.attrs.get("schema_version", 0)) < 2:
        return None, []
    if CRC_DATASET not in f:
        return None, [f"missing dataset '{CRC_DATASET}' (per-chunk checksums)"]
    d = f[CRC_DATASET]
    if d.dtype != np.uint32 or d.shape != (n, len(CRC_COLUMNS)):
        return None, [f"'{CRC_DATASET}' is {d.shape} {d.dtype}, expected ({n}, {len(CRC_COLUMNS)}) uint32"]
    try:
        columns = json.loads(attr_str(d.attrs["columns"]))
        covers = json.loads(attr_str(d.attrs["covers"]))
        table = d[:]
        return {c: table[:, columns.index(c)] for c in covers}, []
    except (KeyError, ValueError, TypeError) as e:
        return None, [f"'{CRC_DATASET}' has malformed columns/covers attributes ({type(e).__name__})"]


def _jpeg_crc_problems(f: h5py.File, n: int, crcs: np.ndarray) -> list[str]:
    if "color" not in f or h5py.check_vlen_dtype(f["color"].dtype) is None or f["color"].shape != (n,):
        return []
    d = f["color"]
    bad = [i for i in range(n) if crc32(d[i]) != int(crcs[i])]
    if bad:
        return [f"{len(bad)} colour JPEG(s) do not match their checksum (first: frame {bad[0]}): "
                "the bytes changed after writing"]
    return []


def _chunk_crc_problems(f: h5py.File, n: int, crc: dict) -> list[str]:
    """The stored bytes of every depth / label chunk against its CRC-32."""
    problems = []
    for name in ("depth", "labels"):
        if name not in crc:
            continue
        d, want = f[name], crc[name]
        bad = []
        for i in range(n):
            try:
                _, chunk = d.id.read_direct_chunk((i, 0, 0))
            except (OSError, KeyError, ValueError):
                bad.append(i)
                continue
            if crc32(chunk) != int(want[i]):
                bad.append(i)
        if bad:
            problems.append(f"{len(bad)} {name} chunk(s) do not match their checksum (first: frame {bad[0]}): "
                            "the bytes changed after writing")
    return problems


def _raw_color_problems(f: h5py.File, n: int) -> list[str]:
    """Every raw colour chunk reads (HDF5 checks its Fletcher-32 on the way)."""
    if attr_str(f.attrs.get("color_format", "")) != "raw" or "color" not in f or f["color"].ndim != 4:
        return []
    d = f["color"]
    buf = np.empty(d.shape[1:], dtype=np.uint8)
    bad = []
    for i in range(n):
        try:
            d.read_direct(buf, np.s_[i])
        except OSError:
            bad.append(i)
    return [f"{len(bad)} raw colour chunk(s) unreadable or failing their checksum (first: frame {bad[0]})"] \
        if bad else []


def _meta_problems(meta: ShardMeta) -> list[str]:
    """Root attributes that contradict each other or are out of range."""
    problems = []
    h, w = meta.height, meta.width
    if (meta.intrinsics.width, meta.intrinsics.height) != (w, h):
        problems.append(f"intrinsics are for {meta.intrinsics.width}x{meta.intrinsics.height} "
                        f"but frames are {w}x{h}")
    k = meta.intrinsics
    if not all(np.isfinite(v) for v in (k.fx, k.fy, k.cx, k.cy)) or not (k.fx > 0 and k.fy > 0):
        problems.append(f"intrinsics must be finite with positive focal lengths, got fx={k.fx} fy={k.fy} "
                        f"cx={k.cx} cy={k.cy}")
    if not (np.isfinite(meta.depth_unit_m) and meta.depth_unit_m > 0):
        problems.append(f"depth_unit_m must be positive, got {meta.depth_unit_m}")
    lo, hi = meta.depth_range_m
    if not 0 <= lo < hi:
        problems.append(f"depth_range_m {meta.depth_range_m} is not an increasing range")
    return problems


def _frame_layout_problems(f: h5py.File, h: int, w: int) -> tuple[int | None, list[str]]:
    """(frame count N of the first image dataset found, or None when there is none; problems
    of the image datasets' presence, dtype, shape, chunking and frame counts)."""
    problems = []
    n = None
    for name, dtype in _FRAME_DATASETS.items():
        if name not in f:
            problems.append(f"missing dataset '{name}'")
            continue
        d = f[name]
        if not isinstance(d, h5py.Dataset):
            problems.append(f"'{name}' is not a dataset")
            continue
        if d.dtype != dtype:
            problems.append(f"'{name}' has dtype {d.dtype}, expected {np.dtype(dtype)}")
        if d.ndim != 3 or d.shape[1:] != (h, w):
            problems.append(f"'{name}' has shape {d.shape}, expected (N, {h}, {w})")
        elif d.chunks != (1, h, w):
            problems.append(f"'{name}' chunks {d.chunks}, expected one frame per chunk (1, {h}, {w})")
        n = d.shape[0] if n is None else n
        if d.shape[0] != n:
            problems.append(f"'{name}' has {d.shape[0]} frames, 'depth' has {n}")
    return n, problems


def _frame_layout_ok(f: h5py.File, n: int, h: int, w: int) -> bool:
    return all(k in f and isinstance(f[k], h5py.Dataset) and f[k].shape == (n, h, w) and f[k].dtype == t
               for k, t in _FRAME_DATASETS.items())


def _count_problems(f: h5py.File, n: int) -> list[str]:
    """The depth unit attribute, and the ``n_frames`` attribute against the N stored frames."""
    problems = []
    if "depth" in f and "depth_unit_m" not in f["depth"].attrs:
        problems.append("'depth' lacks the depth_unit_m attribute")
    n_attr = f.attrs.get("n_frames")
    if n_attr is not None and int(n_attr) != n:
        problems.append(f"n_frames attribute {int(n_attr)} != {n} stored frames")
    return problems


def _scalar_problems(f: h5py.File, n: int) -> list[str]:
    problems = []
    for name, dtype in _SCALAR_DATASETS.items():
        if name not in f:
            problems.append(f"missing dataset '{name}'")
            continue
        d = f[name]
        if d.dtype != dtype or d.shape != (n,):
            problems.append(f"'{name}' is {d.shape} {d.dtype}, expected ({n},) {np.dtype(dtype)}")
    return problems


def _source_index_problems(f: h5py.File, n: int, source_frame_range: tuple[int, int]) -> list[str]:
    lo, hi = source_frame_range
    if not n or "source_index" not in f or f["source_index"].shape != (n,):
        return []
    si = f["source_index"][:]
    problems = []
    if si.min() < lo or si.max() >= hi:
        problems.append(f"source_index spans [{si.min()}, {si.max()}] outside source_frame_range [{lo}, {hi})")
    steps = np.diff(si)
    if steps.size and steps.min() <= 0:
        k = int(np.flatnonzero(steps <= 0)[0])
        what = "duplicated" if steps[k] == 0 else "decreases"
        problems.append(f"source_index is not strictly increasing: frame {k + 1} {what} "
                        f"({int(si[k])} then {int(si[k + 1])})")
    return problems


def _status_problems(f: h5py.File, n: int) -> list[str]:
    if "status" not in f or f["status"].shape != (n,):
        return []
    st = f["status"][:]
    bad = np.flatnonzero(st > max(Status))
    if bad.size:
        return [f"{bad.size} frame(s) have unknown status codes (first: frame {bad[0]} code {st[bad[0]]})"]
    return []


def _color_problems(f: h5py.File, n: int, h: int, w: int) -> list[str]:
    fmt = attr_str(f.attrs.get("color_format", ""))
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
    bad = [i for i in range(n) if not is_jpeg(d[i])]
    if bad:
        return [f"{len(bad)} colour image(s) are not JPEG data (first: frame {bad[0]})"]
    return []


def _chunk_problems(f: h5py.File, n: int, h: int, w: int) -> list[str]:
    """Every depth and label chunk decompresses; label values are in {0, 1, 2}."""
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
    problems = [f"{len(idx)} {what} chunk(s) unreadable (first: frame {idx[0]})"
                for what, idx in unreadable.items() if idx]
    if bad_frames:
        problems.append(f"{len(bad_frames)} frame(s) have label values outside {{0,1,2}} "
                        f"(first: frame {bad_frames[0]})")
    return problems
