"""Record3D "RGBD mp4" export: one H.264 stream, depth as hue on the left, RGB on the right.

Each frame is 2W x H: the left W x H half encodes depth as HSV hue (depth_m = 3 * hue,
hue in [0, 1)), the right half is the colour image. The intrinsics are a JSON object
``{"intrinsicMatrix": [9 values, column-major]}`` stored in the file's trailing ``udta``
atom; we find it by scanning the last bytes of the file.

Hue decoding is done in floating point (8-bit RGB gives ~2 mm depth steps before video
compression). Dark or grey pixels (V or S below :data:`MIN_SAT_VAL`) carry no hue and are
invalid. If the matrix's principal point says it is for a larger image of the same aspect
ratio (Record3D writes K at the phone's native RGB resolution), it is rescaled to the half.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.errors import RecordingError
from glovelabel.readers.av_util import decoded_frames, open_av, pix_fmt
from glovelabel.readers.base import Frame, ReadOptions, Recording, check_registration, select
from glovelabel.readers.container import ContainerRecording

#: Bytes at the end of the file searched for the intrinsics JSON.
TAIL_BYTES = 1 << 20
#: Below this saturation or value (0..1) a depth pixel is treated as invalid.
MIN_SAT_VAL = 0.25
_KEY = b'{"intrinsicMatrix"'


def find_intrinsic_matrix(path: Path) -> list[float] | None:
    """The 9 values of ``intrinsicMatrix`` from the file tail (column-major), or None."""
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            f.seek(max(0, size - TAIL_BYTES))
            tail = f.read()
    except OSError:
        return None
    pos = tail.rfind(_KEY)
    if pos < 0:
        return None
    try:
        obj, _ = json.JSONDecoder().raw_decode(tail[pos:].decode("utf-8", errors="replace"))
        values = [float(v) for v in obj["intrinsicMatrix"]]
    except (ValueError, KeyError, TypeError):
        return None
    return values if len(values) == 9 else None


def decode_hue_depth(rgb: np.ndarray) -> np.ndarray:
    """uint8 HxWx3 RGB hue-encoded depth -> float32 HxW metres (3 * hue), NaN invalid."""
    import cv2

    hsv = cv2.cvtColor(rgb.astype(np.float32) * np.float32(1 / 255), cv2.COLOR_RGB2HSV)
    depth = hsv[..., 0] * np.float32(3.0 / 360.0)  # float HSV hue is in degrees
    depth[(hsv[..., 1] < MIN_SAT_VAL) | (hsv[..., 2] < MIN_SAT_VAL)] = np.nan
    return depth


class RGBDMp4Recording(ContainerRecording):
    """A Record3D RGBD mp4 (see module doc); colour and depth are registered by construction."""

    format_name = "record3d-rgbd-mp4"

    def __init__(self, path: Path, container, *, registration: str = "auto", **_ignored: Any):
        super().__init__(path)
        check_registration(path, registration, ("auto", "color"))
        s = next(s for s in container.streams if s.type == "video")
        self._color_index = self._depth_index = s.index
        w2, h = s.codec_context.width, s.codec_context.height
        if w2 % 2:
            raise RecordingError(path, f"RGBD mp4 frame width {w2} is odd: cannot split depth | colour halves")
        w = w2 // 2
        K = np.asarray(find_intrinsic_matrix(path), dtype=np.float64).reshape(3, 3).T
        intr = Intrinsics.from_K(K, w, h)
        native_w, native_h = 2 * intr.cx, 2 * intr.cy
        if native_w > 1.5 * w and abs(native_w / native_h - w / h) < 0.05:
            intr = Intrinsics.from_K(K, round(native_w), round(native_h)).resized(w, h)
        self.intrinsics = intr
        rate = s.average_rate or s.guessed_rate
        self.fps = float(rate) if rate else None
        self.n_frames = int(s.frames) or None
        self.source_info.update({
            "container": container.format.name,
            "stream": {"index": s.index, "codec": s.codec_context.name, "pix_fmt": pix_fmt(s), "size": [w2, h]},
            "depth_encoding": "hue, depth_m = 3 * hue", "intrinsics_source": "recording (udta intrinsicMatrix)",
            "registration": "none (depth and colour halves share one grid)",
        })

    # one stream holds both halves: the two-stream packet selection of containers does not apply
    _frames_at = Recording._frames_at

    def keyframe_indices(self, start: int, end: int) -> list[int] | None:
        return None

    def _frames(self, start: int, end: int | None, every: int, options: ReadOptions) -> Iterator[Frame]:
        # one stream, converted with swscale (as the hue-depth decoding was calibrated): no
        # raw payloads, and the options of the two-stream containers do not apply
        container = open_av(self.path)
        try:
            s = container.streams[self._color_index]
            s.thread_type = "AUTO"
            t0 = None
            i = -1
            for _packet, f in decoded_frames(self, container.demux(s)):
                i += 1
                t0 = f.time if t0 is None else t0
                if end is not None and i >= end:
                    return
                if not select(i, start, end, every):
                    continue
                rgb = f.to_ndarray(format="rgb24")  # (swscale, as the hue-depth decoding was calibrated)
                w = rgb.shape[1] // 2
                yield Frame(i, float((f.time or 0.0) - (t0 or 0.0)), np.ascontiguousarray(rgb[:, w:]),
                            decode_hue_depth(rgb[:, :w]))
        finally:
            container.close()
