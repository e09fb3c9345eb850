"""Fixtures for the reader tests: small synthetic scenes and recordings written on the fly."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from glovelabel.camera import Intrinsics

H, W = 48, 64
INTR = Intrinsics(60.0, 61.0, 31.5, 23.5, W, H)


def scene(i: int, h: int = H, w: int = W) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``i`` of a moving scene: (uint8 RGB colour, uint16 depth in mm).

    A near square (500 + i mm) on a far ramp background; the square is bright in colour so
    colour and depth edges coincide.
    """
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    depth = (900 + 2 * jj + i).astype(np.uint16)
    x0 = 8 + 2 * i
    square = (jj >= x0) & (jj < x0 + 16) & (ii >= 12) & (ii < 32)
    depth[square] = 500 + i
    depth[:2, :2] = 0  # a few invalid pixels
    color = np.zeros((h, w, 3), np.uint8)
    color[..., 2] = 60
    color[square] = (230, 200, 40)
    return color, depth


def write_r3d(path: Path, n: int = 3, *, w: int = 64, h: int = 48, dw: int = 16, dh: int = 12,
              K=(60.0, 0, 0, 0, 61.0, 0, 31.5, 23.5, 1), skip: tuple[str, ...] = (),
              bad_depth: tuple[int, ...] = (), conf=None) -> dict:
    """A tiny Record3D .r3d; returns the depth maps (metres) and colours it stored."""
    import cv2
    import liblzfse

    rng = np.random.default_rng(1)
    depths, colors = [], []
    meta = {"w": w, "h": h, "dw": dw, "dh": dh, "fps": 60, "K": list(K),
            "frameTimestamps": [100.0 + i / 60 for i in range(n)]}
    with zipfile.ZipFile(path, "w") as z:
        if "metadata" not in skip:
            z.writestr("metadata", json.dumps(meta))
        for i in range(n):
            d = (0.4 + 0.05 * i + 0.01 * rng.random((dh, dw))).astype(np.float32)
            d[0, 0] = np.nan
            color = np.zeros((h, w, 3), np.uint8)
            color[:, : w // 2] = (200, 30, 30)
            color[:, w // 2:] = (20, 40, 220)
            depths.append(d)
            colors.append(color)
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(color, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
            z.writestr(f"rgbd/{i}.jpg", jpg.tobytes())
            if not (i == n - 1 and "depth" in skip):
                data = b"\x00garbage" if i in bad_depth else liblzfse.compress(d.tobytes())
                z.writestr(f"rgbd/{i}.depth", data)
            c = np.full((dh, dw), 2, np.uint8) if conf is None else conf(i)
            if c is not None:
                z.writestr(f"rgbd/{i}.conf", liblzfse.compress(np.ascontiguousarray(c, np.uint8).tobytes()))
    return {"depths": depths, "colors": colors, "meta": meta}


@pytest.fixture
def container_factory(tmp_path):
    """Write an RGBD container of ``n`` scene frames; keyword args go to the writer."""
    from glovelabel.synth.formats import write_rgbd_container

    def make(name: str = "rec.mkv", n: int = 6, depth_fn=None, **kw) -> Path:
        frames = [scene(i) for i in range(n)]
        depths = [depth_fn(d) if depth_fn else d for _, d in frames]
        kw.setdefault("intrinsics", INTR)
        if name.endswith(".mov"):
            kw.setdefault("depth_codec", "png")
        return write_rgbd_container(tmp_path / name, [c for c, _ in frames], depths, **kw)

    return make
