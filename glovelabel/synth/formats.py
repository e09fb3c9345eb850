"""Writers of recordings in the layouts the readers document (docs/formats/readers.md).

Given frames in memory, they write a file that :func:`glovelabel.readers.open_recording`
reads back: a generic colour + gray16 depth container (:func:`write_rgbd_container`) and a
Record3D-style RGBD mp4 (:func:`write_rgbd_mp4`). They are the reference writers of those
layouts for the reader tests, the decode benchmark and anyone producing such files; the
full synthetic scene generator (:mod:`glovelabel.synth.recording`) renders the frames and
writes its own container. Not a general recorder: every frame is given, none is captured.
Depth for the container is uint16 in millimetres (0 = invalid) unless ``depth_unit_m`` says
another unit; for the RGBD mp4 it is float32 metres (NaN invalid).
"""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Iterable

import numpy as np

from glovelabel.camera import Intrinsics


def write_rgbd_container(path: Path, colors: Iterable[np.ndarray], depths_mm: Iterable[np.ndarray], *,
                         fps: int = 30, intrinsics: Intrinsics | None = None, depth_unit_m: float | None = None,
                         color_codec: str = "libx264", depth_codec: str = "ffv1", titles: bool = True,
                         extra_depth: Iterable[np.ndarray] = (), gop: int | None = None) -> Path:
    """Write a colour (yuv420p) + gray16le depth container (format from the suffix).

    ``colors``: uint8 HxWx3 RGB frames; ``depths_mm``: uint16 HxW frames (one per colour
    frame); ``extra_depth``: depth frames appended after the last colour frame (a stream
    with a frame more). Metadata ``intrinsics`` / ``depth_unit_m`` go in the container tags.
    """
    import av

    path = Path(path)
    colors, depths = list(colors), list(depths_mm)
    h, w = colors[0].shape[:2]
    options = {"movflags": "use_metadata_tags"} if path.suffix.lower() in (".mov", ".mp4") else {}
    with av.open(str(path), "w", options=options) as c:
        if intrinsics is not None:
            c.metadata["intrinsics"] = intrinsics.to_json()
        if depth_unit_m is not None:
            c.metadata["depth_unit_m"] = repr(depth_unit_m)
        cs = c.add_stream(color_codec, rate=fps)
        cs.width, cs.height, cs.pix_fmt = w, h, "yuv420p"
        if color_codec == "libx264":
            cs.options = {"preset": "ultrafast", "crf": "18"}
        if gop is not None:
            cs.gop_size = gop
        ds = c.add_stream(depth_codec, rate=fps)
        dh, dw = depths[0].shape
        ds.width, ds.height, ds.pix_fmt = dw, dh, "gray16le" if depth_codec != "png" else "gray16be"
        if depth_codec == "ffv1":  # level 3 with slice CRCs: corruption is detected, not decoded silently
            ds.options = {"level": "3", "slicecrc": "1"}
        if titles:
            for s, name in ((cs, "COLOR"), (ds, "DEPTH")):
                s.metadata["title"] = name
                s.metadata["handler_name"] = name
        tb = Fraction(1, fps)
        for i, (rgb, dep) in enumerate(zip(colors, depths, strict=True)):
            _mux(c, cs, av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24"), i, tb)
            _mux(c, ds, _gray16(av, dep, ds.pix_fmt), i, tb)
        for j, dep in enumerate(extra_depth):
            _mux(c, ds, _gray16(av, dep, ds.pix_fmt), len(colors) + j, tb)
        for s in (cs, ds):
            for p in s.encode(None):
                c.mux(p)
    return path


def _gray16(av, dep: np.ndarray, fmt: str):
    return av.VideoFrame.from_ndarray(np.ascontiguousarray(dep.astype(np.uint16)), format=fmt)


def _mux(c, stream, frame, i: int, tb: Fraction) -> None:
    frame.pts = i
    frame.time_base = tb
    for p in stream.encode(frame):
        c.mux(p)


def write_rgbd_mp4(path: Path, depths_m: list[np.ndarray], colors: list[np.ndarray], K_colmajor: list[float],
                   fps: int = 30) -> Path:
    """Write a Record3D-style RGBD mp4: one H.264 stream, depth hue-encoded on the left half
    (hue = depth_m / 3), RGB on the right half, and a trailing top-level ``udta`` box whose
    payload holds ``{"intrinsicMatrix": K}`` (K column-major, pixels at the RGB half)."""
    import av
    import cv2

    path = Path(path)
    h, w = colors[0].shape[:2]
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height, s.pix_fmt = 2 * w, h, "yuv444p"
        s.options = {"preset": "ultrafast", "qp": "0"}
        for i, (d, rgb) in enumerate(zip(depths_m, colors, strict=True)):
            # Float HSV (hue in degrees) so the only quantisation is the 8-bit RGB result.
            hue = np.clip(np.nan_to_num(d, nan=0.0) / 3.0, 0, 0.999).astype(np.float32) * 360.0
            hsv = np.stack([hue, np.ones_like(hue), np.isfinite(d).astype(np.float32)], axis=-1)
            left = np.rint(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255).astype(np.uint8)
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(np.concatenate([left, rgb], axis=1)),
                                               format="rgb24")
            _mux(c, s, frame, i, Fraction(1, fps))
        for p in s.encode(None):
            c.mux(p)
    payload = json.dumps({"intrinsicMatrix": list(map(float, K_colmajor))}).encode()
    with open(path, "ab") as f:
        f.write((8 + len(payload)).to_bytes(4, "big") + b"udta" + payload)
    return path
