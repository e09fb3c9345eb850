"""Tiny synthetic glove scenes for the colour / label / ingest tests (no renderer needed).

Two filled ellipses of given HSV colours on a noisy grey background, with a depth map that
puts the "hands" at 0.6 m in front of a 1.2 m wall. The exact ground-truth labels are returned.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np

GREEN = (60, 200, 190)  # OpenCV HSV
RED = (1, 210, 180)  # straddles the hue wrap once noise is added


def load():
    """This module, importable from test files under --import-mode=importlib."""
    spec = importlib.util.spec_from_file_location("c2_blobs", Path(__file__))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def hsv_to_rgb(hsv) -> tuple[int, int, int]:
    return tuple(int(v) for v in cv2.cvtColor(np.uint8([[hsv]]), cv2.COLOR_HSV2RGB)[0, 0])


def scene(h=240, w=320, left_hsv=GREEN, right_hsv=RED, shift=0, seed=0, noise=6.0, hue_noise=True):
    """(rgb uint8 HxWx3, depth float32 HxW metres, labels uint8 HxW) with the LEFT glove on the
    image's right side (camera faces the person). ``shift`` moves both blobs right (pixels)."""
    rng = np.random.default_rng(seed)
    hsv = np.zeros((h, w, 3), np.uint8)
    hsv[..., 1] = 30
    hsv[..., 2] = 120
    labels = np.zeros((h, w), np.uint8)
    left_c = (int(w * 0.70) + shift, h // 2)
    right_c = (int(w * 0.30) + shift, h // 2)
    axes = (w // 10, h // 5)
    for lab, centre, colour in ((1, left_c, left_hsv), (2, right_c, right_hsv)):
        m = np.zeros((h, w), np.uint8)
        cv2.ellipse(m, centre, axes, 0, 0, 360, 1, -1)
        hsv[m > 0] = colour
        labels[m > 0] = lab
    hsv = hsv.astype(np.int16)
    if hue_noise:
        hsv[..., 0] += rng.integers(-3, 4, (h, w)).astype(np.int16)
        hsv[..., 0] %= 180
    hsv[..., 1:] += rng.normal(0, noise, (h, w, 2)).astype(np.int16)
    hsv = np.clip(hsv, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    depth = np.full((h, w), 1.2, np.float32)
    depth[labels > 0] = 0.6
    return rgb, depth, labels


def rect_of(labels: np.ndarray, value: int, pad: int = 8) -> tuple[int, int, int, int]:
    """X,Y,W,H bounding box (pixels) of label ``value``, padded."""
    ys, xs = np.nonzero(labels == value)
    x0, y0 = max(0, xs.min() - pad), max(0, ys.min() - pad)
    return int(x0), int(y0), int(xs.max() + pad - x0), int(ys.max() + pad - y0)


def write_recording(path: Path, n: int = 24, h: int = 240, w: int = 320, depth_fn=None, fps: int = 30):
    """A .mov/.mkv of ``n`` blob frames (blobs drift right 1 px/frame) via glovelabel.synth.recording.

    Returns the (n, h, w) uint8 ground-truth labels. ``depth_fn(i, depth)`` may edit the depth.
    """
    from glovelabel.camera import Intrinsics
    from glovelabel.synth.recording import create_recording, encode_depth_mm

    intr = Intrinsics(w * 0.9, w * 0.9, w / 2, h / 2, w, h)
    gts = np.zeros((n, h, w), np.uint8)
    with create_recording(path, intr, fps, "c2-blobs") as (rec, _):
        for i in range(n):
            rgb, depth, lab = scene(h, w, shift=i, seed=i)
            if depth_fn is not None:
                depth = depth_fn(i, depth)
            rec.write(rgb, encode_depth_mm(depth))
            gts[i] = lab
    return gts


def write_r3d(path: Path, n: int = 4, h: int = 240, w: int = 320, low_conf_rows: int = 0) -> None:
    """A Record3D .r3d of blob frames: JPEG colour at w x h, LZFSE float32 depth at half size;
    with ``low_conf_rows`` > 0 also confidence maps, 0 (low) in the first that many depth rows
    and 2 (high) below."""
    import json
    import zipfile

    import liblzfse

    meta = {"w": w, "h": h, "dw": w // 2, "dh": h // 2, "fps": 30,
            "K": [w * 0.9, 0, 0, 0, w * 0.9, 0, w / 2, h / 2, 1], "frameTimestamps": [i / 30 for i in range(n)]}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("metadata", json.dumps(meta))
        for i in range(n):
            rgb, depth, _ = scene(h, w, shift=i, seed=i)
            ok, jpg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
            z.writestr(f"rgbd/{i}.jpg", jpg.tobytes())
            z.writestr(f"rgbd/{i}.depth", liblzfse.compress(np.ascontiguousarray(depth[::2, ::2]).tobytes()))
            if low_conf_rows:
                conf = np.full((h // 2, w // 2), 2, np.uint8)
                conf[:low_conf_rows] = 0
                z.writestr(f"rgbd/{i}.conf", liblzfse.compress(conf.tobytes()))


def write_colour_only(path: Path, n: int = 3, h: int = 240, w: int = 320) -> None:
    """A .mov with one H.264 colour stream and no depth stream."""
    import av

    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        for i in range(n):
            frame = av.VideoFrame.from_ndarray(scene(h, w, seed=i)[0], format="rgb24")
            for pkt in s.encode(frame):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
