"""Frame folders: colour images + 16-bit depth PNGs (registered, same size).

Layouts, tried in this order:
1. TUM RGB-D: ``DIR/rgb.txt`` + ``DIR/depth.txt`` ("timestamp path" lines); each colour
   frame is associated with the nearest unused depth frame within 20 ms. Default depth
   scale 5000 (TUM: 5000 = 1 m).
2. Sub-folders ``DIR/{color,colour,rgb,image,images}/`` + ``DIR/depth/``: paired by file
   stem when the stems agree, else by sorted order when the counts agree.
3. Pairs by name in ``DIR`` itself: ``X_color.png`` / ``X_depth.png`` (also ``rgb``,
   ``colour``), or exactly one colour image and one depth image.
Depth scale = raw units per metre (1000 = millimetres, the default outside TUM); given by
``depth_scale``, else the sidecar's ``depth_scale``. Timestamps come from TUM lists or from
numeric file names (seconds), else they are NaN (unknown).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from glovelabel.camera import Intrinsics, depth_from_uint16
from glovelabel.errors import RecordingError
from glovelabel.readers.base import (
    Frame,
    ReadOptions,
    Recording,
    check_registration,
    color_to_grid,
    decode_threads,
    depth_to_color_grid,
    ordered_map,
    resolve_intrinsics,
    select,
    sidecar_depth_scale,
)

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm")
COLOR_DIRS = ("color", "colour", "rgb", "image", "images")
COLOR_TOKENS = ("color", "colour", "rgb")
#: TUM association tolerance, seconds.
TUM_MAX_DT = 0.02


def _images(d: Path) -> list[Path]:
    return sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXT)


def _read_list(path: Path) -> list[tuple[float, str]]:
    out = []
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise RecordingError(path, f"cannot read the frame list ({e})") from None
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            out.append((float(parts[0]), parts[1]))
        except (ValueError, IndexError):
            raise RecordingError(path, f"line {n}: expected 'timestamp filename', got {line!r}") from None
    return out


def associate(rgb: list[tuple[float, str]], depth: list[tuple[float, str]], max_dt: float = TUM_MAX_DT
              ) -> list[tuple[float, str, str]]:
    """TUM association: (rgb time s, rgb file, depth file) for the closest pairs within ``max_dt``,
    each depth frame used once (greedy on time difference, like TUM's associate.py)."""
    dts = np.array([t for t, _ in depth])
    cand = []
    for i, (t, _) in enumerate(rgb):
        if len(dts) == 0:
            break
        j0 = int(np.searchsorted(dts, t))
        for j in (j0 - 1, j0, j0 + 1):
            if 0 <= j < len(dts) and abs(dts[j] - t) <= max_dt:
                cand.append((abs(dts[j] - t), i, j))
    cand.sort()
    used_r, used_d, pairs = set(), set(), []
    for _, i, j in cand:
        if i not in used_r and j not in used_d:
            used_r.add(i)
            used_d.add(j)
            pairs.append((rgb[i][0], rgb[i][1], depth[j][1]))
    return sorted(pairs)


def _stem_time(p: Path) -> float:
    try:
        return float(p.stem)
    except ValueError:
        return math.nan


def find_pairs(path: Path) -> tuple[list[tuple[float, Path, Path]], str]:
    """(timestamp or NaN, colour file, depth file) pairs and the layout name."""
    if (path / "rgb.txt").is_file() and (path / "depth.txt").is_file():
        rgb, dep = _read_list(path / "rgb.txt"), _read_list(path / "depth.txt")
        pairs = [(t, path / r, path / d) for t, r, d in associate(rgb, dep)]
        if not pairs:
            raise RecordingError(path, f"rgb.txt and depth.txt have no frames within {TUM_MAX_DT * 1000:.0f} ms")
        return pairs, "tum"
    depth_dir = path / "depth"
    color_dir = next((path / n for n in COLOR_DIRS if (path / n).is_dir()), None)
    if depth_dir.is_dir() and color_dir is not None:
        cols, deps = _images(color_dir), _images(depth_dir)
        if not cols or not deps:
            raise RecordingError(path, f"{color_dir.name}/ has {len(cols)} and depth/ has {len(deps)} images")
        dmap = {p.stem: p for p in deps}
        matched = [(c, dmap[c.stem]) for c in cols if c.stem in dmap]
        if matched:
            return [(_stem_time(c), c, d) for c, d in matched], f"{color_dir.name}+depth folders"
        if len(cols) != len(deps):
            raise RecordingError(path, f"{len(cols)} colour and {len(deps)} depth images with no common names: "
                                 "cannot pair them")
        return [(_stem_time(c), c, d) for c, d in zip(cols, deps, strict=True)], f"{color_dir.name}+depth folders (by order)"
    files = _images(path)
    pairs = []
    for f in files:
        low = f.stem.lower()
        if "depth" not in low:
            continue
        for tok in COLOR_TOKENS:
            stem = low.replace("depth", tok)
            match = [c for c in files if c.stem.lower() == stem]
            if match:
                pairs.append((math.nan, match[0], f))
                break
    if pairs:
        return sorted(pairs, key=lambda p: p[1].name), "pairs by name"
    deps = [f for f in files if "depth" in f.stem.lower()]
    cols = [f for f in files if f not in deps]
    if len(deps) == 1 and len(cols) == 1:
        return [(math.nan, cols[0], deps[0])], "single pair"
    raise RecordingError(path, "not a frame folder: expected rgb.txt + depth.txt, color/ (or rgb/) + depth/ "
                         "sub-folders, or *_color.* + *_depth.* image pairs")


class FolderRecording(Recording):
    """A folder of registered colour + 16-bit depth images (see module doc for layouts)."""

    format_name = "frame-folder"

    def __init__(self, path: Path, *, intrinsics: Intrinsics | str | None = None, depth_scale: float | None = None,
                 intrinsics_file: Path | None = None, registration: str = "auto", **_ignored: Any):
        super().__init__(path)
        check_registration(path, registration, ("auto", "color", "depth"))
        self._pairs, layout = find_pairs(path)
        c0, d0 = self._read_color(self._pairs[0][1]), self._read_depth_raw(self._pairs[0][2])
        (ch, cw), (dh, dw) = c0.shape[:2], d0.shape
        if (cw, ch) != (dw, dh) and (registration == "auto" or abs(cw / ch - dw / dh) > 0.01):
            raise RecordingError(self._pairs[0][2], f"depth is {dw}x{dh} but colour is {cw}x{ch}: not registered"
                                 + ("" if abs(cw / ch - dw / dh) > 0.01 else
                                    "; pass registration 'color' or 'depth' if it is aligned"))
        self._grid = (dw, dh) if registration == "depth" else (cw, ch)
        self._color_hw, self._depth_hw = (ch, cw), (dh, dw)
        if depth_scale is not None:
            scale, src = float(depth_scale), "argument"
        elif (side := sidecar_depth_scale(path, intrinsics_file)) is not None:
            scale, src = side, "sidecar"
        else:
            scale, src = (5000.0, "default (TUM)") if layout == "tum" else (1000.0, "default (millimetres)")
        if not scale > 0:
            raise RecordingError(path, f"depth scale must be positive, got {scale}")
        self._unit_m = 1.0 / scale
        self.intrinsics, intr_src = resolve_intrinsics(path, cw, ch, from_recording=None, intrinsics=intrinsics,
                                                       intrinsics_file=intrinsics_file)
        if self._grid != (cw, ch):
            self.intrinsics = self.intrinsics.resized(*self._grid)
        self.n_frames = len(self._pairs)
        times = [t for t, _, _ in self._pairs]
        t0 = times[0]
        self._times = [t - t0 if math.isfinite(t0) else math.nan for t in times]
        if len(times) > 1 and all(math.isfinite(t) for t in times) and times[-1] > times[0]:
            self.fps = (len(times) - 1) / (times[-1] - times[0])
        self.source_info.update({"layout": layout, "depth_scale": scale, "depth_scale_source": src,
                                 "depth_unit_m": self._unit_m, "intrinsics_source": intr_src,
                                 "color_size": [cw, ch], "depth_size": [dw, dh]})

    def _read_color(self, p: Path) -> np.ndarray:
        import cv2

        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise RecordingError(p, "cannot read colour image")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _read_depth_raw(self, p: Path) -> np.ndarray:
        import cv2

        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise RecordingError(p, "cannot read depth image")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise RecordingError(p, f"depth image is {raw.dtype} with shape {raw.shape}, need 16-bit single channel")
        return raw

    def _read(self, i: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(colour, depth) of pair ``i`` on the common grid, or None if unreadable or of another
        size (a frame of another size would break the grid). Safe to call from several threads."""
        w, h = self._grid
        _, cp, dp = self._pairs[i]
        try:
            color = self._read_color(cp)
            depth = depth_from_uint16(self._read_depth_raw(dp), self._unit_m)
        except RecordingError:  # one unreadable image: skip and count, like a bad packet
            return None
        if color.shape[:2] != self._color_hw or depth.shape != self._depth_hw:
            return None
        return color_to_grid(color, w, h), depth_to_color_grid(depth, w, h)

    def _frames(self, start: int, end: int | None, every: int, options: ReadOptions) -> Iterator[Frame]:
        n = len(self._pairs) if end is None else min(end, len(self._pairs))
        todo = [i for i in range(n) if select(i, start, end, every)]
        # the images of a pair are independent of the others': PNG/JPEG decoding (which
        # releases the GIL) runs on a few threads, frames come out in order
        for i, got in ordered_map(self._read, todo, decode_threads(), "folder-decode"):
            if got is None:
                self.n_skipped += 1
                continue
            yield Frame(i, self._times[i], got[0], got[1])
