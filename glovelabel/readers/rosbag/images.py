"""Image messages of a ROS bag to arrays: ``sensor_msgs/Image`` and ``CompressedImage``.

Colour comes out as uint8 HxWx3 RGB; depth as the stream's uint16 steps (``16UC1`` / ``mono16``,
0 invalid; the unit is the recording's business) or float32 metres (``32FC1``, NaN invalid).
Encodings follow ``sensor_msgs/image_encodings.h`` (matched case-insensitively), plus
librealsense's names for the formats ROS has none for (``z16``, ``yuyv``, ``uyvy``).
``yuv422`` is UYVY byte order in ROS and in librealsense (``RS2_FORMAT_UYVY``).
Compressed colour is JPEG or PNG (``image_transport`` ``compressed``); compressed depth is
``compressedDepth`` PNG (its 12-byte header, then the PNG; 32FC1 is stored as quantised
inverse depth). Anything else is an :class:`ImageError` naming the encoding.
"""

from __future__ import annotations

import numpy as np

#: colour encodings -> (channels, bytes per channel)
COLOR_ENCODINGS = {"rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4, "8uc4": 4, "mono8": 1, "8uc1": 1,
                   "yuv422": 2, "uyvy": 2, "yuv422_yuy2": 2, "yuyv": 2}
#: depth encodings -> numpy dtype of one pixel
DEPTH_ENCODINGS = {"16uc1": np.uint16, "mono16": np.uint16, "z16": np.uint16, "32fc1": np.float32}
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_COMPRESSED_DEPTH_HEADER = 12  # int32 format, float32 depthQuantA, float32 depthQuantB


class ImageError(ValueError):
    """An image message this codec cannot turn into an array (encoding, size, payload)."""


def is_compressed(msg) -> bool:
    """Whether ``msg`` is a ``CompressedImage`` (it has ``format`` instead of ``encoding``)."""
    return hasattr(msg, "format") and not hasattr(msg, "encoding")


def describe(msg) -> str:
    """The encoding (raw) or format (compressed) string of an image message."""
    return str(msg.format if is_compressed(msg) else msg.encoding)


def _pixels(msg, channels: int, dtype) -> np.ndarray:
    """The raw image as an H x W (x C) array of ``dtype`` (row padding of ``step`` dropped)."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    row = w * channels * item
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or step < row or data.size < step * (h - 1) + row:
        raise ImageError(f"{w}x{h} image with step {step} needs {step * h} bytes, message has {data.size}")
    rows = data[: step * h].reshape(h, step) if data.size >= step * h else \
        np.lib.stride_tricks.as_strided(data, (h, row), (step, 1))
    # a copy, always: the frame must be writable and must not pin the bag's message buffer
    px = np.array(rows[:, :row], copy=True).view(np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<"))
    px = px.astype(dtype, copy=False)
    return px.reshape(h, w, channels) if channels > 1 else px.reshape(h, w)


def color_rgb(msg) -> np.ndarray:
    """uint8 HxWx3 RGB of a colour image message (a fresh, writable array)."""
    import cv2

    if is_compressed(msg):
        buf = np.asarray(msg.data, dtype=np.uint8)
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
        if bgr is None:
            raise ImageError(f"compressed colour ({describe(msg)!r}) does not decode as JPEG or PNG")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    enc = str(msg.encoding).lower()
    if enc not in COLOR_ENCODINGS:
        raise ImageError(f"unsupported colour encoding {msg.encoding!r} (supported: {', '.join(COLOR_ENCODINGS)})")
    ch = COLOR_ENCODINGS[enc]
    if ch == 2:  # packed 4:2:2, two bytes per pixel
        px = _pixels(msg, 2, np.uint8)
        code = cv2.COLOR_YUV2RGB_UYVY if enc in ("yuv422", "uyvy") else cv2.COLOR_YUV2RGB_YUYV
        return cv2.cvtColor(px, code)
    px = _pixels(msg, ch, np.uint8)
    if enc == "rgb8":
        return px  # _pixels made a copy already
    if enc in ("bgr8", "8uc3"):  # 8UC3 carries no order; cv_bridge treats it as BGR
        return cv2.cvtColor(px, cv2.COLOR_BGR2RGB)
    if enc == "rgba8":
        return cv2.cvtColor(px, cv2.COLOR_RGBA2RGB)
    if enc in ("bgra8", "8uc4"):
        return cv2.cvtColor(px, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(px, cv2.COLOR_GRAY2RGB)


def depth_array(msg) -> np.ndarray:
    """Depth of an image message: uint16 HxW steps (0 invalid) or float32 HxW metres (NaN invalid)."""
    if is_compressed(msg):
        return _compressed_depth(msg)
    enc = str(msg.encoding).lower()
    if enc not in DEPTH_ENCODINGS:
        raise ImageError(f"unsupported depth encoding {msg.encoding!r} (supported: 16UC1, mono16, 32FC1)")
    px = _pixels(msg, 1, DEPTH_ENCODINGS[enc])
    if px.dtype == np.float32:
        px = np.where(np.isfinite(px) & (px > 0), px, np.float32(np.nan)).astype(np.float32)
    return px


def _compressed_depth(msg) -> np.ndarray:
    import cv2

    fmt = describe(msg).lower()
    if "compresseddepth" not in fmt or "rvl" in fmt:
        raise ImageError(f"unsupported compressed depth format {describe(msg)!r} (supported: compressedDepth png)")
    buf = np.asarray(msg.data, dtype=np.uint8)
    img = cv2.imdecode(buf[_COMPRESSED_DEPTH_HEADER:], cv2.IMREAD_UNCHANGED) if buf.size > 12 else None
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise ImageError(f"compressed depth ({describe(msg)!r}) is not a 16-bit single-channel PNG")
    if fmt.startswith("32fc1"):  # quantised inverse depth: z = A / (v - B), 0 invalid
        qa, qb = np.frombuffer(buf[4:12].tobytes(), "<f4")
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.float32(qa) / (img.astype(np.float32) - np.float32(qb))
        return np.where(img > 0, z, np.float32(np.nan)).astype(np.float32)
    return img
