"""Reading shards: :func:`open_shard` gives a lazy :class:`Shard` (one frame's chunks per read;
``mode="r+"`` for review edits), and the checks every open makes (schema, version, the
completeness marker)."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Iterable

import h5py
import numpy as np

from glovelabel.errors import ShardError
from glovelabel.shards.codecs import decode_jpeg, depth_from_raw
from glovelabel.shards.integrity import CRC_DATASET, crc32
from glovelabel.shards.schema import READABLE_VERSIONS, SCHEMA, SCHEMA_VERSION, ShardMeta, Status, attr_str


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
        self.color_format = attr_str(f.attrs.get("color_format", "jpeg"))
        self._source_index = f["source_index"][:]
        self._timestamps = f["timestamp"][:]
        if mode == "r":
            # Lazy: many shards may be listed at once; data access reopens the file.
            self.close()

    # -- file handle ---------------------------------------------------------------------------
    def _file(self) -> h5py.File:
        if self._f is None or self._pid != os.getpid():
            self._f = open_checked(self.path, self.mode)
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
        return depth_from_raw(self.depth_raw(i), self.depth_unit_m)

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

    def quality(self) -> np.ndarray | None:
        """(n, len(COLUMNS)) float32 quality rows the labeller wrote (glovelabel.quality), in
        the shard's frame order; None for a shard without them (written before they existed,
        or by a tool). Columns stored under other names are matched by name (NaN if absent)."""
        from glovelabel.quality import COLUMNS, DATASET

        f = self._file()
        if DATASET not in f:
            return None
        d = f[DATASET]
        try:
            data = d[:]
            names = json.loads(attr_str(d.attrs.get("columns", "[]")))
        except OSError as e:
            raise ShardError(self.path, f"'{DATASET}' data unreadable ({' '.join(str(e).split())[:100]})") from None
        except ValueError:
            names = []
        if not (isinstance(names, list) and all(isinstance(c, str) for c in names)):
            names = []
        if (data.ndim != 2 or len(data) != self.n_frames or not np.issubdtype(data.dtype, np.number)
                or (names and data.shape[1] != len(names))):
            raise ShardError(self.path, f"malformed '{DATASET}' dataset: shape {data.shape} {data.dtype}, "
                                        f"expected ({self.n_frames}, {len(names) or len(COLUMNS)}) numbers")
        if list(names) == list(COLUMNS):
            return data.astype(np.float32)
        out = np.full((len(data), len(COLUMNS)), np.nan, np.float32)
        for j, c in enumerate(COLUMNS):
            if c in names:
                out[:, j] = data[:, names.index(c)]
        return out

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
        _refresh_crc(f, "labels", i)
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


def _refresh_crc(f: h5py.File, name: str, i: int) -> None:
    """After frame ``i`` of ``name`` was rewritten in place: its CRC-32, where the shard keeps one
    for that dataset (HDF5 recomputes a Fletcher-32 itself)."""
    if CRC_DATASET not in f:
        return
    crc = f[CRC_DATASET]
    columns = json.loads(attr_str(crc.attrs.get("columns", "[]")))
    if name in json.loads(attr_str(crc.attrs.get("covers", "[]"))):
        _, chunk = f[name].id.read_direct_chunk((i,) + (0,) * (f[name].ndim - 1))
        crc[i, columns.index(name)] = crc32(chunk)


def open_h5(path: Path, mode: str) -> h5py.File:
    """The HDF5 file at ``path``; ShardError with a one-line reason if it cannot be opened."""
    if not path.exists():
        raise ShardError(path, "no such shard file")
    try:
        return h5py.File(path, mode)
    except OSError as e:
        text = " ".join(str(e).split())
        # HDF5's own phrase for a file lock held elsewhere; other messages contain "lock" too
        # ("sblock" of a truncated file), which must not read as a lock
        if "unable to lock file" in text:
            raise ShardError(path, "locked: another process (a writer or reviewer) has it open") from None
        if "truncated file" in text:
            raise ShardError(path, "truncated: the file is shorter than its HDF5 header says (a copy or "
                                   "download that did not finish?)") from None
        if "already open" in text:
            raise ShardError(path, "already open in this process in another mode; close it first") from None
        raise ShardError(path, f"not a readable HDF5 file ({text[:120]})") from None


def header_problems(f: h5py.File) -> list[str]:
    """The first problem of the root attributes that make a file a readable shard (schema,
    version, completeness marker), or []."""
    a = f.attrs
    schema = attr_str(a.get("schema", ""))
    if schema != SCHEMA:
        return [f"wrong schema {schema!r} (expected {SCHEMA!r})" if schema else "no 'schema' attribute: "
                "not a glovelabel segmentation shard"]
    version = a.get("schema_version")
    if version is None or int(version) not in READABLE_VERSIONS:
        return [f"unsupported schema_version {version} (this tool reads {', '.join(map(str, READABLE_VERSIONS))}; "
                f"it writes {SCHEMA_VERSION})"]
    if int(a.get("complete", 0)) != 1:
        return ["incomplete shard (writer did not finish; 'complete' attribute is not 1)"]
    return []


def open_checked(path: Path, mode: str) -> h5py.File:
    """:func:`open_h5`, then ShardError unless the header is sound and the datasets every
    reader needs are present."""
    f = open_h5(path, mode)
    problems = header_problems(f)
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
