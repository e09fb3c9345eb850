"""What the demo reads: any recording ``glovelabel.readers.open_recording`` opens, seg shards
(``glovelabel.shards``), or a folder of 16-bit depth PNGs alone (no colour; the networks need
none), all as one stream of :class:`InputFrame`.

``glovelabel``'s folder reader pairs colour with depth and refuses a folder without colour, so
depth-only folders are read here (:class:`DepthFolder`): every ``*.png`` in the folder, sorted
by name, must be single-channel 16-bit; ``depth_scale`` is raw units per metre (1000 = mm),
``intrinsics`` "fx,fy,cx,cy" in pixels (required: a depth PNG has no calibration).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.errors import ConfigError, InputError


@dataclass(frozen=True, eq=False)
class InputFrame:
    """One frame: ``index`` in the source's numbering, ``source`` its file name (or None),
    ``timestamp`` seconds (NaN unknown), ``depth_m`` HxW float32 metres (NaN invalid),
    ``color`` HxWx3 uint8 RGB on the same grid, or None."""

    index: int
    source: str | None
    timestamp: float
    depth_m: np.ndarray
    color: np.ndarray | None


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """"fx,fy,cx,cy" (pixels) to four floats; ConfigError naming --intrinsics otherwise."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals) or vals[0] <= 0 or vals[1] <= 0:
        raise ConfigError(f"--intrinsics must be fx,fy,cx,cy in pixels (fx, fy > 0), got {text!r}")
    return vals


def _read_png16(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(path, "not a readable image")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise InputError(path, f"not a single-channel 16-bit depth PNG ({img.dtype}, {img.ndim} dims)")
    return img


def is_depth_folder(path: Path) -> bool:
    """True when ``path`` is a folder whose images are all ``.png`` and the first is 16-bit gray."""
    import cv2

    if not path.is_dir():
        return False
    imgs = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not imgs or any(p.suffix.lower() != ".png" for p in imgs):
        return False
    first = cv2.imread(str(imgs[0]), cv2.IMREAD_UNCHANGED)
    return first is not None and first.dtype == np.uint16 and first.ndim == 2


class Source:
    """A frame stream: ``intrinsics`` (pixels of the frames), ``n_frames`` (None unknown),
    ``has_color``, ``fps`` (frames per second, for smoothing when timestamps are missing)."""

    intrinsics: Intrinsics
    n_frames: int | None
    has_color: bool
    fps: float = 30.0
    kind: str = ""

    def frames(self) -> Iterator[InputFrame]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        pass


class DepthFolder(Source):
    """A folder of 16-bit depth PNGs, no colour (see the module doc)."""

    kind = "depth PNG folder"

    def __init__(self, path: Path, depth_scale: float | None, intrinsics: str | None, fps: float = 30.0):
        if intrinsics is None:
            raise ConfigError(f"{path}: a folder of depth PNGs needs --intrinsics fx,fy,cx,cy")
        scale = 1000.0 if depth_scale is None else float(depth_scale)
        if not scale > 0:
            raise ConfigError(f"--depth-scale must be positive, got {depth_scale}")
        self.files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() == ".png")
        h, w = _read_png16(self.files[0]).shape
        fx, fy, cx, cy = parse_intrinsics(intrinsics)
        self.intrinsics = Intrinsics(fx, fy, cx, cy, w, h)
        self.unit_m, self.n_frames, self.has_color, self.fps = 1.0 / scale, len(self.files), False, fps

    def frames(self) -> Iterator[InputFrame]:
        for i, p in enumerate(self.files):
            raw = _read_png16(p)
            if raw.shape != (self.intrinsics.height, self.intrinsics.width):
                raise InputError(p, f"is {raw.shape[1]}x{raw.shape[0]}, the folder's first PNG is "
                                    f"{self.intrinsics.width}x{self.intrinsics.height}")
            d = np.where(raw > 0, raw.astype(np.float32) * np.float32(self.unit_m), np.float32(np.nan))
            yield InputFrame(i, p.name, i / self.fps, d, None)


class ShardSource(Source):
    """Seg shards (files, folders of them, manifest.json): every frame, shard after shard."""

    kind = "seg shards"

    def __init__(self, paths: list[Path]):
        from glovelabel.shards import open_shard

        self.shards = [open_shard(p) for p in paths]
        sizes = {(s.width, s.height) for s in self.shards}
        if len(sizes) > 1:
            raise InputError(paths[0], f"shards of different sizes: {sorted(sizes)}")
        self.intrinsics = self.shards[0].meta.intrinsics
        self.n_frames = sum(s.n_frames for s in self.shards)
        self.has_color = all(s.has_color for s in self.shards)

    def frames(self) -> Iterator[InputFrame]:
        for s in self.shards:
            for i in range(s.n_frames):
                yield InputFrame(int(s.source_index[i]), f"{s.path.name}#{i}", float(s.timestamps[i]), s.depth(i),
                                 s.color(i) if self.has_color else None)


class RecordingSource(Source):
    """Anything ``open_recording`` opens (containers, Azure Kinect, .r3d, frame folders)."""

    def __init__(self, path: Path, depth_scale: float | None, intrinsics: str | None):
        from glovelabel.readers import open_recording

        self.rec = open_recording(path, intrinsics=intrinsics, depth_scale=depth_scale)
        self.kind = type(self.rec).__name__
        self.intrinsics = self.rec.intrinsics
        self.n_frames = getattr(self.rec, "n_frames", None)
        self.has_color = True
        fps = getattr(self.rec, "fps", None)
        self.fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else 30.0
        # The folder reader keeps (timestamp, colour path, depth path) per frame; its depth file
        # name is the frame's "source" in joints.jsonl. Other readers have no per-frame files.
        self._names = [Path(p[2]).name for p in getattr(self.rec, "_pairs", [])] or None

    def frames(self) -> Iterator[InputFrame]:
        for f in self.rec.frames():
            name = self._names[f.index] if self._names and 0 <= f.index < len(self._names) else None
            d = f.depth_m()
            yield InputFrame(f.index, name, float(f.timestamp), d, f.rgb() if f.color is not None
                             or f.color_i420 is not None or f.color_jpeg is not None else None)

    def close(self) -> None:
        self.rec.close()


def open_input(path: str | os.PathLike, depth_scale: float | None = None, intrinsics: str | None = None) -> Source:
    """The :class:`Source` for ``path`` (see the module doc); InputError / RecordingError /
    ShardError / ConfigError (all GloveLabelError) name what is wrong."""
    from glovelabel.shards import SCHEMA, find_shards

    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file or folder")
    if is_depth_folder(path):
        return DepthFolder(path, depth_scale, intrinsics)
    if path.suffix.lower() == ".h5" or path.name == "manifest.json" or (
            path.is_dir() and any(path.glob("*.h5")) and not any(path.glob("*.png"))):
        if path.suffix.lower() == ".h5" and not _is_seg_shard(path, SCHEMA):
            raise InputError(path, "an HDF5 file that is not a glovelabel seg shard")
        return ShardSource(find_shards([path]))
    return RecordingSource(path, depth_scale, intrinsics)


def _is_seg_shard(path: Path, schema: str) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            s = f.attrs.get("schema")
    except OSError:
        raise InputError(path, "not a readable HDF5 file") from None
    return (s.decode() if isinstance(s, bytes) else s) == schema
