"""Record3D ``.r3d`` (iPhone LiDAR / TrueDepth): a zip of JPEG colour + LZFSE float32 depth.

Layout: ``metadata`` (JSON: ``w``, ``h`` RGB size; ``dw``, ``dh`` depth size; ``fps``; ``K``
9 values column-major, pixels at RGB resolution; ``frameTimestamps`` seconds),
``rgbd/N.jpg``, ``rgbd/N.depth`` (LZFSE of dh*dw float32 metres, NaN/0 invalid),
``rgbd/N.conf`` (LZFSE uint8 confidence 0/1/2 per depth pixel, optional). ``min_confidence``
1 or 2 makes depth below that confidence invalid (NaN); 0 (default) keeps every measurement.

The depth map is lower resolution than the colour image. ``registration``:
``color`` (= ``auto``): depth upsampled nearest-neighbour to the colour grid, so colour
labels keep their full resolution and no depth value is invented across an edge;
``depth``: colour area-downsampled to the depth grid (honest 1:1 depth, small images).
"""

from __future__ import annotations

import json
import re
import threading
import zipfile
import zlib
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.errors import ConfigError, RecordingError
from glovelabel.readers.base import (
    Frame,
    ReadOptions,
    Recording,
    check_registration,
    color_to_grid,
    decode_threads,
    depth_to_color_grid,
    ordered_map,
    select,
)

_FRAME_RE = re.compile(r"^rgbd/(\d+)\.(jpg|depth|conf)$")


class R3DRecording(Recording):
    """A Record3D .r3d zip; frames are decoded on demand (random access is cheap)."""

    format_name = "record3d-r3d"

    def __init__(self, path: Path, *, registration: str = "auto", min_confidence: int = 0, **_ignored: Any):
        super().__init__(path)
        check_registration(path, registration, ("auto", "color", "depth"))
        if min_confidence not in (0, 1, 2):
            raise ConfigError(f"--min-confidence must be 0, 1 or 2 (Record3D confidence), got {min_confidence}")
        self._min_conf = int(min_confidence)
        self._zip_lock = threading.Lock()
        try:
            self._zip = zipfile.ZipFile(path)
        except zipfile.BadZipFile:
            raise RecordingError(path, "not a Record3D .r3d file (not a zip archive, or truncated)") from None
        except OSError as e:
            raise RecordingError(path, f"cannot read ({e.strerror})") from None
        if "metadata" not in self._zip.namelist():
            self._zip.close()
            raise RecordingError(path, "truncated .r3d: the metadata entry is missing")
        try:
            meta = json.loads(self._zip.read("metadata"))
            self._w, self._h = int(meta["w"]), int(meta["h"])
            self._dw, self._dh = int(meta["dw"]), int(meta["dh"])
            K = np.asarray(meta["K"], dtype=np.float64).reshape(3, 3).T  # column-major on disk
            fps = meta.get("fps")
        except KeyError as e:
            self._zip.close()
            raise RecordingError(path, f"corrupt .r3d: metadata lacks {e}") from None
        except (ValueError, TypeError, zipfile.BadZipFile) as e:
            self._zip.close()
            raise RecordingError(path, f"corrupt .r3d metadata ({e})") from None
        entries: dict[int, set[str]] = {}
        for name in self._zip.namelist():
            m = _FRAME_RE.match(name)
            if m:
                entries.setdefault(int(m.group(1)), set()).add(m.group(2))
        self._indices = sorted(i for i, kinds in entries.items() if "jpg" in kinds)
        if not self._indices:
            self._zip.close()
            raise RecordingError(path, "truncated .r3d: no rgbd/N.jpg frames")
        no_depth = [i for i in self._indices if "depth" not in entries[i]]
        if no_depth:
            self._zip.close()
            raise RecordingError(path, f"truncated .r3d: {len(no_depth)} frame(s) lack rgbd/N.depth "
                                 f"(first: rgbd/{no_depth[0]}.depth)")
        ts = meta.get("frameTimestamps") or []
        self._timestamps = [float(t) - float(ts[0]) for t in ts] if ts else None
        self.fps = float(fps) if fps else None
        self.n_frames = len(self._indices)
        rgb_intr = Intrinsics.from_K(K, self._w, self._h)
        self._grid = (self._dw, self._dh) if registration == "depth" else (self._w, self._h)
        self.intrinsics = rgb_intr.resized(*self._grid)
        self.source_info.update({
            "rgb_size": [self._w, self._h], "depth_size": [self._dw, self._dh],
            "depth_unit_m": "float32 metres", "intrinsics_source": "recording (metadata K)",
            "has_confidence": any("conf" in entries[i] for i in self._indices),
            "min_confidence": self._min_conf,
            "registration": ("colour area-downsampled to the depth grid" if registration == "depth"
                             else "depth upsampled nearest-neighbour to the colour grid"),
        })

    def _timestamp(self, i: int) -> float:
        if self._timestamps is not None and i < len(self._timestamps):
            return self._timestamps[i]
        return i / self.fps if self.fps else float(i)

    def _entry(self, name: str) -> bytes:
        # one reader of the archive at a time; decoding the bytes runs in parallel (see _frames)
        with self._zip_lock:
            return self._zip.read(name)

    def _read(self, i: int) -> tuple[np.ndarray, np.ndarray, bytes | None, bool] | None:
        """(colour, depth, the JPEG if colour is on its own grid, confidence map missing) of frame
        ``i``, or None for a damaged entry. Safe to call from several threads."""
        import cv2
        import liblzfse

        try:
            jpg_bytes = self._entry(f"rgbd/{i}.jpg")
            jpg = np.frombuffer(jpg_bytes, np.uint8)
            raw = liblzfse.decompress(self._entry(f"rgbd/{i}.depth"))
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError, liblzfse.error):  # a damaged entry, not a bug
            return None
        bgr = cv2.imdecode(jpg, cv2.IMREAD_COLOR)
        if bgr is None or len(raw) != self._dw * self._dh * 4:
            return None
        depth = np.frombuffer(raw, dtype=np.float32).reshape(self._dh, self._dw).copy()
        depth[~(depth > 0)] = np.nan  # 0 and NaN both mean "no measurement"
        no_conf = False
        if self._min_conf:
            conf = self._confidence(i)
            if conf is None:  # no (readable) map for this frame: its depth is kept, and counted
                no_conf = True
            else:
                depth[conf < self._min_conf] = np.nan
        color = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if color.shape[:2] != (self._h, self._w):
            return None
        w, h = self._grid
        same = color.shape[:2] == (h, w)  # colour kept as recorded: its JPEG can be stored as is
        return (color_to_grid(color, w, h), depth_to_color_grid(depth, w, h), (jpg_bytes if same else None),
                no_conf)

    def _confidence(self, i: int) -> np.ndarray | None:
        """The dh x dw uint8 confidence map of frame ``i`` (0 low .. 2 high), or None."""
        import liblzfse

        try:
            raw = liblzfse.decompress(self._entry(f"rgbd/{i}.conf"))
        except (KeyError, zipfile.BadZipFile, zlib.error, OSError, EOFError, liblzfse.error):
            return None
        if len(raw) != self._dw * self._dh:
            return None
        return np.frombuffer(raw, np.uint8).reshape(self._dh, self._dw)

    def _frames(self, start: int, end: int | None, every: int, options: ReadOptions) -> Iterator[Frame]:
        todo = [i for i in self._indices if (end is None or i < end) and select(i, start, end, every)]
        # frames are independent zip entries, decoded on a few threads (on one, the reader was
        # what bounded ingest: docs/adr/0007-readers-and-registration.md)
        for i, got in ordered_map(self._read, todo, decode_threads(), "r3d-decode"):
            if got is None:  # a damaged entry: skip it, count it
                self.n_skipped += 1
                continue
            if got[3]:
                self.source_info["frames_without_confidence"] = self.source_info.get("frames_without_confidence", 0) + 1
            yield Frame(i, self._timestamp(i), got[0], got[1], color_jpeg=got[2])

    def close(self) -> None:
        """Close the zip archive."""
        self._zip.close()
        super().close()
