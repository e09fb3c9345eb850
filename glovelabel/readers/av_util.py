"""PyAV helpers shared by the container readers (generic, Azure Kinect, Record3D RGBD mp4).

Opening a file, demux + decode with bad packets counted, stream tags and pixel formats, and
the conversions of decoded frames to numpy: RGB, the decoder's I420 planes, 16-bit depth.
Nothing here knows a recording layout; :mod:`glovelabel.readers.sniff` and the readers do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

import numpy as np

from glovelabel.camera import I420Planes
from glovelabel.errors import RecordingError

GRAY16 = ("gray16le", "gray16be")


def open_av(path: Path):
    """``av.open`` with the failure modes turned into one-line RecordingErrors."""
    import av

    try:
        return av.open(str(path), metadata_errors="ignore")
    except av.FFmpegError as e:
        raise RecordingError(path, f"not a readable recording ({type(e).__name__}: {e.strerror or e})") from None


def decoded_frames(rec, packets, skip=None, flush: bool = False) -> Iterator[tuple[Any, Any]]:
    """(packet, frame) for every frame the demuxed ``packets`` decode to. An undecodable packet
    is skipped and counted in ``rec.n_skipped`` (``rec``: the Recording being read); a demuxer
    error (a truncated or corrupt tail) ends the stream, counted too, with
    ``rec.source_info["truncated"]``. Packets for which ``skip(packet)`` is true are not decoded
    at all. ``flush``: when ``packets`` ends, drain the decoders of the streams seen (for a demux
    stopped before the end of the file, whose decoders still hold frames: frame threads, B-frame
    reordering)."""
    import av

    last: dict[int, Any] = {}
    while True:
        try:
            packet = next(packets)
        except StopIteration:
            if flush:
                yield from _drained(av, last.values())
            return
        except av.FFmpegError:  # truncated / corrupt tail: keep what decoded
            rec.n_skipped += 1
            rec.source_info["truncated"] = True
            return
        if skip is not None and skip(packet):
            continue
        if flush:
            last[packet.stream.index] = packet
        try:
            decoded = packet.decode()
        except av.FFmpegError:
            rec.n_skipped += 1
            continue
        for f in decoded:
            yield packet, f


def _drained(av, last_packets) -> Iterator[tuple[Any, Any]]:
    """(packet, frame) for the frames still held by the decoders of these streams."""
    for p in last_packets:
        try:
            frames = p.stream.decode(None)
        except av.FFmpegError:
            continue
        for f in frames:
            yield p, f


def stream_tags(stream) -> dict[str, str]:
    """Stream (or container) metadata with lower-cased keys."""
    return {str(k).lower(): str(v) for k, v in dict(stream.metadata).items()}


def stream_role(stream) -> str | None:
    """'color' / 'depth' / None from the stream's title, name or handler_name (Matroska
    keeps ``title``; QuickTime files carry ``name`` / ``handler_name`` instead)."""
    tags = stream_tags(stream)
    for key in ("title", "name", "handler_name"):
        name = tags.get(key, "").strip().lower()
        if name in ("depth", "depthvideohandler") or name.startswith("depth"):
            return "depth"
        if name in ("color", "colour", "rgb") or name.startswith(("color", "colour", "rgb")):
            return "color"
    return None


def pix_fmt(stream) -> str | None:
    """The stream's decoder pixel format (e.g. 'gray16be'), or None."""
    try:
        return stream.codec_context.pix_fmt
    except Exception:  # a stream without a decoder: not video we can use
        return None


def codec_intra_only(stream) -> bool:
    """Whether the stream's codec codes every frame on its own (MJPEG, PNG); False if unknown."""
    try:
        return bool(stream.codec_context.codec.intra_only)
    except Exception:  # no decoder: frames() reports it
        return False


def is_i420(frame) -> bool:
    """Whether a decoded PyAV frame is yuv420p with even sides (so its planes are I420)."""
    return frame.format.name == "yuv420p" and frame.width % 2 == 0 and frame.height % 2 == 0


def frame_rgb(frame) -> np.ndarray:
    """HxWx3 uint8 RGB of a decoded PyAV video frame.

    yuv420p (what H.264/HEVC decoders give) goes through OpenCV's I420 conversion, which
    releases the GIL; PyAV's swscale path holds it, and ingest's other threads would wait for
    it (docs/adr/0010-ingest-throughput.md). Both use BT.601 video range.
    """
    return frame_rgb_i420(frame)[0]


def frame_rgb_i420(frame) -> tuple[np.ndarray, np.ndarray | None]:
    """(:func:`frame_rgb`, the decoder's I420 planes as one ``(3H/2) x W`` uint8 array, or None
    when the frame is not yuv420p with even sides). Ingest encodes the review JPEG from the
    planes (:func:`glovelabel.shards.encode_jpeg_i420`)."""
    import cv2

    if is_i420(frame):
        i420 = frame_i420(frame)
        return cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420), i420
    return frame.to_ndarray(format="rgb24"), None


def _plane_views(frame) -> I420Planes:
    """The Y, U, V planes of a yuv420p PyAV frame (even sides) as views of its buffers, cropped to
    the frame's width (strided where the decoder pads its rows)."""
    h, w = frame.height, frame.width
    views = []
    for plane, (ph, pw) in zip(frame.planes, ((h, w), (h // 2, w // 2), (h // 2, w // 2)), strict=True):
        views.append(np.frombuffer(plane, np.uint8).reshape(-1, plane.line_size)[:ph, :pw])
    return I420Planes(*views)


def frame_i420(frame) -> np.ndarray:
    """The planes of a yuv420p PyAV frame (even sides) as one ``(3H/2) x W`` uint8 array, Y then
    U then V: what ``frame.to_ndarray()`` gives, in one copy per plane instead of two."""
    return _plane_views(frame).contiguous()


def frame_i420_planes(frame) -> "I420Planes | np.ndarray":
    """The planes of a yuv420p PyAV frame (even sides) as :class:`~glovelabel.camera.I420Planes`
    views of the decoder's buffers (no copy; they keep the frame alive), or :func:`frame_i420`'s
    copy when a plane's rows are padded."""
    planes = _plane_views(frame)
    if all(p.flags.c_contiguous for p in (planes.y, planes.u, planes.v)):
        return planes
    return planes.contiguous()


def frame_gray16(frame) -> np.ndarray:
    """HxW native-endian uint16 of a gray16le/gray16be PyAV frame.

    A numpy view of the plane cast to native order in one pass: PyAV's to_ndarray()
    byte-swaps gray16be in place with the GIL held."""
    name = frame.format.name
    if name not in GRAY16:
        return frame.to_ndarray()
    plane = frame.planes[0]
    h, w = plane.height, plane.width
    view = np.frombuffer(plane, dtype=">u2" if name == "gray16be" else "<u2")
    return view.reshape(h, plane.line_size // 2)[:, :w].astype(np.uint16)
