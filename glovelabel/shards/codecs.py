"""Per-frame codecs of a shard: depth metres <-> uint16 steps, the deflate chunk compressor,
the HDF5 filter settings of each compression name, and the colour JPEG (from RGB or straight
from a decoder's I420 planes).

OpenCV is imported inside the functions that use it: ``glovelabel --help`` and the readers
import this package and need not load it.
"""

from __future__ import annotations

import numpy as np
import simplejpeg
from isal import isal_zlib

from glovelabel.camera import i420_planes, i420_to_rgb
from glovelabel.shards.schema import COMPRESSIONS, DEFAULT_JPEG_QUALITY


def filter_kwargs(compression: str) -> dict:
    """h5py ``create_dataset`` filter arguments for a compression name (ValueError if unknown)."""
    if compression == "none":
        return {}
    if compression == "deflate":
        return {"compression": "gzip", "compression_opts": 1}
    if compression == "lzf":
        return {"compression": "lzf", "shuffle": True}
    if compression.startswith("gzip-"):
        return {"compression": "gzip", "compression_opts": int(compression[5:]), "shuffle": True}
    raise ValueError(f"unknown compression {compression!r} (choose from {', '.join(COMPRESSIONS)})")


def deflate(data) -> bytes:
    """zlib-format level-1 stream of ``data``: what HDF5's deflate filter at level 1 reads back.
    ISA-L makes the same format as zlib, several times faster, and releases the GIL."""
    return isal_zlib.compress(data, 1)


def depth_to_raw(depth_m: np.ndarray, unit_m: float) -> np.ndarray:
    """float32 metres (NaN invalid) to uint16 steps of ``unit_m`` metres (0 = invalid or out of range).

    Same values as ``camera.depth_to_uint16`` (round half to even), but in cv2, which releases
    the GIL, so it can run on a worker thread beside decoding.
    """
    import cv2

    d = np.asarray(depth_m, dtype=np.float32)
    valid = cv2.inRange(d, 0.0, 65535.0 * unit_m)  # NaN, inf and negatives fail
    raw = cv2.multiply(d, 1.0 / unit_m, dtype=cv2.CV_16U)
    return cv2.bitwise_and(raw, raw, mask=valid)


def depth_from_raw(raw: np.ndarray, unit_m: float) -> np.ndarray:
    """uint16 steps of ``unit_m`` metres (0 invalid) to float32 metres (NaN invalid)."""
    d = raw.astype(np.float32) * np.float32(unit_m)
    d[raw == 0] = np.nan
    return d


def encode_jpeg(color_rgb: np.ndarray, quality: int = DEFAULT_JPEG_QUALITY) -> np.ndarray:
    """HxWx3 uint8 RGB to JPEG bytes (as a 1-D uint8 array)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(color_rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.reshape(-1)


def decode_jpeg(data: np.ndarray) -> np.ndarray:
    """JPEG bytes (1-D uint8) to HxWx3 uint8 RGB; ValueError if undecodable."""
    import cv2

    bgr = cv2.imdecode(np.asarray(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("undecodable JPEG")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def is_jpeg(b: np.ndarray) -> bool:
    """SOI marker at the start, EOI at the end: catches empty and truncated entries cheaply."""
    return b.size >= 4 and b[0] == 0xFF and b[1] == 0xD8 and b[-2] == 0xFF and b[-1] == 0xD9


def _full_range(y: np.ndarray, *chroma: np.ndarray) -> tuple[np.ndarray, ...]:
    """BT.601 video range (Y 16..235, Cb/Cr 16..240) to the full range JFIF assumes: clamp, then
    one scale-and-round pass per plane (cheaper than a cv2.LUT, same values). Returns the
    luma plane, then each chroma plane given."""
    import cv2

    ay, ac = 255.0 / 219.0, 255.0 / 224.0
    out = [cv2.convertScaleAbs(cv2.max(y, 16), alpha=ay, beta=-16.0 * ay)]
    for c in chroma:
        out.append(cv2.convertScaleAbs(cv2.min(cv2.max(c, 16), 240), alpha=ac, beta=128.0 - 128.0 * ac))
    return tuple(out)


def encode_jpeg_i420(i420, quality: int = DEFAULT_JPEG_QUALITY) -> np.ndarray | None:
    """JPEG bytes (1-D uint8) straight from a decoder's I420 planes: ``(3H/2) x W`` uint8, Y then
    U then V, or :class:`glovelabel.camera.I420Planes`; BT.601 video range (what H.264/HEVC
    decoders give). None if the layout does not fit (odd size, not uint8; the caller then
    encodes RGB with :func:`encode_jpeg`).

    Decodes to the same colours as the RGB that :func:`glovelabel.readers.av_util.frame_rgb`
    makes of the planes, costs less than RGB through OpenCV, and keeps the decoder's chroma
    instead of subsampling an upsampled copy a second time.
    """
    rows, w = i420.shape
    h = rows * 2 // 3
    if i420.dtype != np.uint8 or h * 3 != rows * 2 or h % 2 or w % 2:
        return None
    y, u, v = _full_range(*i420_planes(i420))
    return np.frombuffer(simplejpeg.encode_jpeg_yuv_planes(y, u, v, quality=int(quality)), np.uint8)


def encode_review_jpeg(color_rgb: np.ndarray | None, i420: np.ndarray | None, quality: int) -> np.ndarray:
    """The review JPEG of a frame: from its I420 planes when given and usable, else from its
    RGB (converted from the planes when only they were given)."""
    out = encode_jpeg_i420(i420, quality) if i420 is not None else None
    if out is None:
        if color_rgb is None:  # planes only, in a layout simplejpeg cannot take
            color_rgb = i420_to_rgb(i420)
        out = encode_jpeg(color_rgb, quality)
    return out
