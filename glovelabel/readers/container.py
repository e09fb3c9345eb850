"""Multi-stream containers (.mov/.mp4/.mkv) read with PyAV: one colour + one 16-bit depth stream.

Layout (the project's own ``glovelabel synth`` output and any recorder that follows it):
a colour video stream (title/handler COLOR, any codec) and a gray16le/gray16be depth stream
(title/handler DEPTH; rawvideo, FFV1 or PNG), depth in millimetres unless the metadata key
``depth_unit_m`` says otherwise, intrinsics as the metadata key ``intrinsics`` (JSON
{"fx","fy","cx","cy","width","height"}, pixels). Colour and depth frames are paired by
presentation time. :func:`open_container` also recognises Azure Kinect and Record3D files
and hands them to their readers.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from glovelabel.camera import I420Planes, Intrinsics, depth_from_uint16
from glovelabel.errors import RecordingError
from glovelabel.readers.base import (
    Frame,
    PendingFrame,
    Recording,
    check_registration,
    color_to_grid,
    depth_to_color_grid,
    resolve_intrinsics,
    select,
    sidecar_depth_scale,
)

GRAY16 = ("gray16le", "gray16be")
#: Depth codecs whose every frame decodes on its own (so undecoded packets cost nothing later).
INTRA_DEPTH_CODECS = frozenset({"png", "rawvideo", "tiff"})
#: frames(start=N) seeks instead of decoding from the beginning when N is at least this.
SEEK_MIN_FRAMES = 60
#: Pairing tolerance when the frame rate is unknown, seconds.
DEFAULT_PAIR_TOLERANCE_S = 0.02


def frame_rgb(frame) -> np.ndarray:
    """HxWx3 uint8 RGB of a decoded PyAV video frame.

    yuv420p (what H.264/HEVC decoders give) goes through OpenCV's I420 conversion, which
    releases the GIL; PyAV's swscale path holds it (~0.2 ms per 640x480 frame, measured
    with py-spy), and ingest's other threads wait for it. Both use BT.601 video range.
    """
    return frame_rgb_i420(frame)[0]


def frame_rgb_i420(frame) -> tuple[np.ndarray, np.ndarray | None]:
    """(:func:`frame_rgb`, the decoder's I420 planes as one ``(3H/2) x W`` uint8 array, or None
    when the frame is not yuv420p with even sides). Ingest encodes the review JPEG from the
    planes (:func:`glovelabel.shards.encode_jpeg_i420`)."""
    import cv2

    if _is_i420(frame):
        i420 = frame_i420(frame)
        return cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420), i420
    return frame.to_ndarray(format="rgb24"), None


#: H.264 colour up to this many pixels is decoded on the reading thread (busy_consumer)
_SMALL_COLOUR_PX = 640 * 480


def _is_i420(frame) -> bool:
    return frame.format.name == "yuv420p" and frame.width % 2 == 0 and frame.height % 2 == 0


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
    byte-swaps gray16be in place with the GIL held (0.3 ms per 640x480 frame, measured)."""
    name = frame.format.name
    if name not in GRAY16:
        return frame.to_ndarray()
    plane = frame.planes[0]
    h, w = plane.height, plane.width
    view = np.frombuffer(plane, dtype=">u2" if name == "gray16be" else "<u2")
    return view.reshape(h, plane.line_size // 2)[:, :w].astype(np.uint16)


def decoded_frames(rec: Recording, packets, skip=None, flush: bool = False) -> Iterator[tuple[Any, Any]]:
    """(packet, frame) for every frame the demuxed ``packets`` decode to. An undecodable packet
    is skipped and counted in ``rec.n_skipped``; a demuxer error (a truncated or corrupt tail)
    ends the stream, counted too, with ``rec.source_info["truncated"]``. Packets for which
    ``skip(packet)`` is true are not decoded at all. ``flush``: when ``packets`` ends, drain the
    decoders of the streams seen (for a demux stopped before the end of the file, whose
    decoders still hold frames: frame threads, B-frame reordering)."""
    import av

    last: dict[int, Any] = {}
    while True:
        try:
            packet = next(packets)
        except StopIteration:
            if flush:
                for p in last.values():
                    try:
                        frames = p.stream.decode(None)
                    except av.FFmpegError:
                        continue
                    for f in frames:
                        yield p, f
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


def open_av(path: Path):
    """``av.open`` with the failure modes turned into one-line RecordingErrors."""
    import av

    try:
        return av.open(str(path), metadata_errors="ignore")
    except av.FFmpegError as e:
        raise RecordingError(path, f"not a readable recording ({type(e).__name__}: {e.strerror or e})") from None


def stream_tags(stream) -> dict[str, str]:
    """Stream metadata with lower-cased keys."""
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


def _codec_intra_only(stream) -> bool:
    try:
        return bool(stream.codec_context.codec.intra_only)
    except Exception:  # no decoder: frames() reports it
        return False


@dataclass(frozen=True)
class _PacketPlan:
    """Which packets :meth:`ContainerRecording.frames_at` decodes: the wanted source indices,
    the colour indices their decoding needs, and the wanted frames' colour times (s)."""

    want: frozenset
    colour: frozenset
    colour_times: tuple

    def until_past(self, packets, colour_index: int, depth_index: int, tol: float):
        """``packets`` until both streams are past the last wanted colour time (+ the pairing
        tolerance): nothing later can be a wanted frame or its partner."""
        t_end = max(self.colour_times) + tol
        past: set[int] = set()
        for packet in packets:
            yield packet
            if packet.pts is not None and packet.stream.index in (colour_index, depth_index) \
                    and float(packet.pts * packet.time_base) > t_end:
                past.add(packet.stream.index)
                if len(past) == 2:
                    return


@dataclass(frozen=True)
class ContainerFrame(Frame):
    """A :class:`Frame` that also carries the depth as the stream stored it, when the reader did
    not resample it: ``depth_raw`` HxW uint16 in ``depth_unit_m`` metres per step (0 invalid),
    so ``depth == depth_from_uint16(depth_raw, depth_unit_m)``. Lets ingest store depth without
    converting metres back to integers."""

    depth_raw: np.ndarray | None = None
    depth_unit_m: float = 0.0
    #: the colour as the decoder gave it, when ``color`` is exactly its conversion: I420 planes,
    #: ``(3H/2) x W`` uint8, BT.601 video range (see :func:`frame_rgb_i420`); else None.
    #: ``color`` itself is None when the reader's ``color_rgb`` is off (then this is set, as
    #: :class:`~glovelabel.camera.I420Planes` views of the decoder's buffers where it can)
    color_i420: "np.ndarray | I420Planes | None" = None

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the common grid, pixels (``depth`` may be None: see
        :attr:`ContainerRecording.depth_metres`)."""
        return (self.depth if self.depth is not None else self.depth_raw).shape  # type: ignore[union-attr]


class ContainerRecording(Recording):
    """PyAV decode of a colour and a depth stream, paired by presentation time.

    Subclasses set ``_color_index``, ``_depth_index`` and implement :meth:`_convert`.
    """

    _color_index: int
    _depth_index: int
    #: False: a frame whose depth needs no resampling carries ``depth=None`` and only
    #: ``depth_raw`` + ``depth_unit_m``; ingest labels from the integers and so skips a
    #: full-frame conversion to metres (~0.2 ms per 640x480 frame)
    depth_metres: bool = True
    #: False: a frame whose colour is the decoder's I420 on the common grid carries
    #: ``color=None`` and only ``color_i420`` (:func:`glovelabel.readers.base.frame_color`
    #: converts); ingest's labeller converts just the boxes it tests and encodes the review
    #: JPEG from the planes, so a full-frame RGB conversion is skipped (~0.1 ms per 640x480 frame)
    color_rgb: bool = True
    #: True when the consumer keeps the cores busy itself (ingest's labelling pool): PNG depth,
    #: which FFmpeg frame-threads, and H.264 colour of at most 640x480 are then decoded on the
    #: reading thread: ~3 % and ~2 % more frames/s end to end (measured on 640x480, where H.264
    #: takes ~0.3 ms a frame). FFV1 keeps its slice threads (one thread: -14 %); other codecs and
    #: larger colour keep FFmpeg's threads, lest one thread become the limit (not measured).
    busy_consumer: bool = False

    @property
    def gives_i420(self) -> bool:
        """Whether frames come with the decoder's I420 planes on the common grid (``color_i420``),
        the input of the labeller's chroma gate. False here; readers that can say so."""
        return False

    def _convert(self, color_frame, depth_frame) -> tuple[np.ndarray, np.ndarray]:
        """(uint8 HxWx3 RGB, float32 HxW metres NaN-invalid) on the common grid."""
        raise NotImplementedError

    def _convert_raw(self, color_frame, depth_frame) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, float,
                                                               np.ndarray | None]:
        """:meth:`_convert` plus the stream's uint16 depth and its unit (metres), when depth is
        on the common grid unchanged (else None, 0), and the colour's I420 planes when colour
        is on the grid unchanged (else None)."""
        color, depth = self._convert(color_frame, depth_frame)
        return color, depth, None, 0.0, None

    def _make_frame(self, index: int, timestamp: float, color_frame, depth_frame) -> "ContainerFrame":
        # on the decoding thread, or a consumer's worker (defer_convert): reads only state
        # set up when the recording was opened
        color, depth, raw, unit, i420 = self._convert_raw(color_frame, depth_frame)
        return ContainerFrame(index, timestamp, color, depth, raw, unit, i420)

    def _pair_tolerance(self) -> float:
        return 0.5 / self.fps if self.fps else DEFAULT_PAIR_TOLERANCE_S

    def _colour_scan(self, end: int) -> dict[int, tuple[float, bool]] | None:
        """{source index: (colour time s, keyframe)} for the colour packets before index ``end``,
        from one demux pass without decoding (cached), or None when packet-level selection is
        not safe: no frame rate or start time, or packets whose times, rounded to frames, are
        not exactly 0, 1, 2, ... in decode order (gaps, variable rate, B-frame reordering)."""
        cached = getattr(self, "_scan_cache", None)
        if cached is not None and (cached[0] >= end or cached[2]):
            return cached[1]
        if self.fps is None:
            return None
        container = open_av(self.path)
        try:
            cs = container.streams[self._color_index]
            self._intra = _codec_intra_only(cs)
            if cs.start_time is None:
                return None
            t0 = float(cs.start_time * cs.time_base)
            scan: dict[int, tuple[float, bool]] | None = {}
            at_eof = True
            try:
                for packet in container.demux(cs):
                    if not packet.size:
                        continue  # the flush packet at the end
                    if packet.pts is None:
                        scan = None
                        break
                    t = float(packet.pts * packet.time_base)
                    k = round((t - t0) * self.fps)
                    if k != len(scan):
                        scan = None
                        break
                    scan[k] = (t, bool(packet.is_keyframe))
                    if k + 1 >= end:
                        at_eof = False
                        break
            except Exception:  # a corrupt tail: decode everything, as frames() would
                scan = None
        finally:
            container.close()
        self._scan_cache = (end, scan, at_eof)
        return scan

    def keyframe_indices(self, start: int, end: int) -> list[int] | None:
        """See :meth:`Recording.keyframe_indices`: the colour keyframes by one demux pass; None
        for intra-only colour codecs (MJPEG: every frame is a keyframe) and for the streams
        :meth:`_colour_scan` declines."""
        scan = self._colour_scan(end)
        if scan is None or self._intra_only_colour():
            return None
        return [k for k, (_t, key) in scan.items() if start <= k < end and key]

    def _intra_only_colour(self) -> bool:
        """Whether the colour codec codes every frame on its own (MJPEG); cached."""
        if getattr(self, "_intra", None) is None:
            container = open_av(self.path)
            try:
                self._intra = _codec_intra_only(container.streams[self._color_index])
            finally:
                container.close()
        return self._intra

    def _frames_at(self, want: list[int]) -> Iterator[Frame]:
        # Only packets a wanted frame needs are decoded: a wanted colour frame's run from the
        # keyframe before it (just itself for a keyframe or an intra-only codec), and the depth
        # packets that pair with a wanted colour frame's time (seeks are not worth it here:
        # the proposal and seed frames lie in the first seconds).
        scan = self._colour_scan(want[-1] + 1)
        if scan is None or want[-1] not in scan:
            return super()._frames_at(want)
        intra = self._intra_only_colour()
        need_colour: set[int] = set()
        for j in want:
            k = j
            while k > 0 and not (intra or scan[k][1]):
                k -= 1
            need_colour.update(range(k, j + 1))
        plan = _PacketPlan(frozenset(want), frozenset(need_colour), tuple(scan[j][0] for j in want))
        return self._decode(want[0], want[-1] + 1, 1, seek=False, plan=plan)

    def _frames(self, start: int, end: int | None, every: int) -> Iterator[Frame]:
        if start >= SEEK_MIN_FRAMES and self.fps is not None:
            it = self._decode(start, end, every, seek=True)
            try:
                frame = next(it)
            except StopIteration:
                frame = None
            if frame is not None and frame.index == self._first_selected(start, end, every):
                self.source_info["seeks"] = self.source_info.get("seeks", 0) + 1
                yield frame
                yield from it
                return
            it.close()  # the seek landed after the start (or found nothing): decode from 0
        yield from self._decode(start, end, every, seek=False)

    @staticmethod
    def _first_selected(start: int, end: int | None, every: int) -> int | None:
        return start if end is None or start < end else None

    def _decode(self, start: int, end: int | None, every: int, seek: bool,
                plan: "_PacketPlan | None" = None) -> Iterator[Frame]:

        container = open_av(self.path)
        try:
            cs = container.streams[self._color_index]
            ds = container.streams[self._depth_index]
            # Frame threading: both decoders run on their own threads while we convert.
            cs.thread_type = "AUTO"
            ds.thread_type = "AUTO"
            if self.busy_consumer:
                if ds.codec_context.name == "png":
                    ds.thread_count = 1
                if cs.codec_context.name == "h264" and \
                        0 < cs.codec_context.width * cs.codec_context.height <= _SMALL_COLOUR_PX:
                    cs.thread_count = 1
            tol = self._pair_tolerance()
            # Depth packets of intra-only codecs that no selected colour frame can pair with are
            # not decoded at all: with --every 6 and up, or the colour proposal's 8 frames over 150,
            # most of the depth decoding (PNG: ~1.3 ms per 640x480 frame) is skipped. A margin of
            # one frame either side keeps timestamp jitter safe (so below every 6, with 3 of every
            # N frames decoded on one thread, it would not pay).
            skip_depth = every >= 6 and self.fps is not None and ds.codec_context.name in INTRA_DEPTH_CODECS
            if plan is not None:
                skip_depth = ds.codec_context.name in INTRA_DEPTH_CODECS
            if skip_depth and plan is None:
                # a frame-threaded decoder hands a frame out only after more packets went in: with
                # the next ones skipped, a selected depth frame would wait for the end of the file
                ds.thread_type = "SLICE"
            cq: deque = deque()  # (colour ordinal, time s, frame)
            dq: deque = deque()  # (time s, frame)
            c_ord = 0
            # Time zero is the colour stream's start, so numbering is the same with or without a seek.
            t0: float | None = float(cs.start_time * cs.time_base) if cs.start_time is not None else None
            if seek:
                if t0 is None or self.fps is None:
                    return
                # Land on the keyframe before the frame ahead of `start`; decode forward from it.
                target = t0 + (start - 1) / self.fps
                container.seek(int(target / cs.time_base), stream=cs, backward=True, any_frame=False)

            def chosen(j: int) -> bool:
                return select(j, start, end, every) and (plan is None or j in plan.want)

            def skip(packet) -> bool:  # a packet no selected frame needs
                if packet.pts is None or t0 is None:
                    return False
                if plan is not None and packet.stream.index == self._color_index:
                    return round((float(packet.pts * packet.time_base) - t0) * self.fps) not in plan.colour
                if not (skip_depth and packet.stream.index == self._depth_index and packet.is_keyframe):
                    return False
                if plan is not None:  # exactly the depth that pairs with a wanted colour time
                    td = float(packet.pts * packet.time_base)
                    return not any(abs(tc - td) <= tol for tc in plan.colour_times)
                k = round((float(packet.pts * packet.time_base) - t0) * self.fps)
                return not any(select(j, start, end, every) for j in (k - 1, k, k + 1))

            packets = container.demux(cs, ds)
            if plan is not None:
                packets = plan.until_past(packets, self._color_index, self._depth_index, tol)
            for packet, f in decoded_frames(self, packets, skip, flush=plan is not None):
                if f.time is None:
                    self.n_skipped += 1
                    continue
                if packet.stream.index == self._color_index:
                    if t0 is None:
                        t0 = f.time
                    # Number frames by time so a dropped packet leaves a gap instead of
                    # renumbering everything after it; never go backwards or repeat.
                    if self.fps:
                        c_ord = max(c_ord, round((f.time - t0) * self.fps))
                    if not skip_depth or chosen(c_ord):
                        # (with skip_depth only selected colour frames wait for a partner:
                        # the others may have no decoded depth, on purpose)
                        cq.append((c_ord, f.time, f))
                    c_ord += 1
                else:
                    dq.append((f.time, f))
                while cq and dq:
                    idx, tc, cf = cq[0]
                    td, df = dq[0]
                    if abs(tc - td) <= tol:
                        cq.popleft()
                        dq.popleft()
                        if chosen(idx):
                            ts = float(tc - (t0 or 0.0))
                            if self.defer_convert:
                                yield PendingFrame(idx, ts, partial(self._make_frame, idx, ts, cf, df))
                            else:
                                yield self._make_frame(idx, ts, cf, df)
                    elif tc < td:  # a colour frame without depth: drop it, depth may match the next
                        cq.popleft()
                        self.source_info["unpaired_color"] = self.source_info.get("unpaired_color", 0) + 1
                    else:
                        dq.popleft()
                        if not skip_depth:  # (with it, the neighbours decoded for the margin are expected)
                            self.source_info["unpaired_depth"] = self.source_info.get("unpaired_depth", 0) + 1
                # Every later colour frame has an ordinal >= this: nothing left to select.
                if end is not None and (cq[0][0] if cq else c_ord) >= end:
                    return
            # Frames left over at the end had no partner (one stream has a frame more).
            for key, q in (("unpaired_color", cq), ("unpaired_depth", () if skip_depth else dq)):
                if q:
                    self.source_info[key] = self.source_info.get(key, 0) + len(q)
        finally:
            container.close()


class GenericContainerRecording(ContainerRecording):
    """Colour + gray16 depth container that is already registered (same pixel grid).

    registration: ``auto``/``color`` = colour grid; if the depth stream has another size
    with the same aspect ratio, ``color`` upsamples depth (nearest) and ``depth``
    downsamples colour; ``auto`` refuses a size mismatch (we cannot know it is aligned).
    """

    format_name = "container"

    def __init__(self, path: Path, container, color_index: int, depth_index: int, *,
                 intrinsics: Intrinsics | str | None, intrinsics_file: Path | None,
                 depth_scale: float | None, registration: str):
        super().__init__(path)
        check_registration(path, registration, ("auto", "color", "depth"))
        self._color_index, self._depth_index = color_index, depth_index
        cs, ds = container.streams[color_index], container.streams[depth_index]
        meta = {str(k).lower(): str(v) for k, v in dict(container.metadata).items()}
        meta_d = stream_tags(ds)
        cw, ch = cs.codec_context.width, cs.codec_context.height
        dw, dh = ds.codec_context.width, ds.codec_context.height
        if (cw, ch) != (dw, dh):
            if registration == "auto" or abs(cw / ch - dw / dh) > 0.01:
                raise RecordingError(path, f"colour is {cw}x{ch} but depth is {dw}x{dh}: not registered"
                                     + ("" if abs(cw / ch - dw / dh) > 0.01 else
                                        "; if depth is aligned at lower resolution pass registration "
                                        "'color' (upsample depth) or 'depth' (downsample colour)"))
        grid = (dw, dh) if registration == "depth" else (cw, ch)
        self._grid = grid
        self._i420_on_grid = pix_fmt(cs) == "yuv420p" and grid == (cw, ch) and cw % 2 == 0 and ch % 2 == 0

        unit, unit_src = self._depth_unit(path, meta, meta_d, depth_scale, intrinsics_file)
        self._unit_m = unit
        rec_intr = self._metadata_intrinsics(path, meta, meta_d)
        self.intrinsics, intr_src = resolve_intrinsics(path, cw, ch, from_recording=rec_intr,
                                                       intrinsics=intrinsics, intrinsics_file=intrinsics_file)
        if grid != (cw, ch):
            self.intrinsics = self.intrinsics.resized(*grid)
        rate = cs.average_rate or cs.guessed_rate
        self.fps = float(rate) if rate else None
        self.n_frames = int(cs.frames) or None
        self.source_info.update({
            "container": container.format.name,
            "color_stream": {"index": color_index, "codec": cs.codec_context.name, "pix_fmt": pix_fmt(cs),
                             "size": [cw, ch]},
            "depth_stream": {"index": depth_index, "codec": ds.codec_context.name, "pix_fmt": pix_fmt(ds),
                             "size": [dw, dh]},
            "depth_unit_m": unit, "depth_unit_source": unit_src,
            "intrinsics_source": intr_src,
            "registration": "none (already registered)" if (cw, ch) == (dw, dh) else
            ("depth upsampled nearest to colour" if grid == (cw, ch) else "colour area-downsampled to depth"),
        })

    @property
    def gives_i420(self) -> bool:
        return self._i420_on_grid and self._resize_to is None

    @staticmethod
    def _depth_unit(path, meta, meta_d, depth_scale, intrinsics_file) -> tuple[float, str]:
        for src in (meta_d, meta):
            if "depth_unit_m" in src:
                try:
                    unit = float(src["depth_unit_m"])
                except ValueError:
                    raise RecordingError(path, f"metadata depth_unit_m={src['depth_unit_m']!r} is not a number") from None
                if not unit > 0:
                    raise RecordingError(path, f"metadata depth_unit_m={unit} must be positive")
                return unit, "metadata"
        if depth_scale is not None:
            return 1.0 / float(depth_scale), "argument"
        side = sidecar_depth_scale(path, intrinsics_file)
        if side is not None:
            return 1.0 / side, "sidecar"
        return 0.001, "default (millimetres)"

    @staticmethod
    def _metadata_intrinsics(path, meta, meta_d) -> Intrinsics | None:
        for src in (meta_d, meta):
            if "intrinsics" in src:
                try:
                    return Intrinsics.from_dict(json.loads(src["intrinsics"]))
                except (ValueError, KeyError, TypeError):
                    raise RecordingError(path, "metadata 'intrinsics' is not JSON with fx, fy, cx, cy, "
                                         "width, height") from None
        return None

    def _convert(self, color_frame, depth_frame) -> tuple[np.ndarray, np.ndarray]:
        return self._convert_raw(color_frame, depth_frame)[:2]

    def _convert_raw(self, color_frame, depth_frame):
        w, h = self._grid
        same_c = (color_frame.height, color_frame.width) == (h, w)
        if not self.color_rgb and same_c and _is_i420(color_frame):
            color, i420 = None, frame_i420_planes(color_frame)
        else:
            color, i420 = frame_rgb_i420(color_frame)
            color = color_to_grid(color, w, h)
        raw = frame_gray16(depth_frame)
        same = raw.shape == (h, w)
        depth = None if same and not self.depth_metres else \
            depth_to_color_grid(depth_from_uint16(raw, self._unit_m), w, h)
        return color, depth, (raw if same else None), \
            (self._unit_m if same else 0.0), (i420 if same_c else None)


def open_container(path: Path, *, intrinsics: Intrinsics | str | None = None, depth_scale: float | None = None,
                   intrinsics_file: Path | None = None, registration: str = "auto", **kwargs: Any) -> Recording:
    """Open a .mov/.mp4/.mkv: Azure Kinect, Record3D RGBD mp4 or a generic colour+depth container."""
    container = open_av(path)
    try:
        video = [s for s in container.streams if s.type == "video"]
        if not video:
            raise RecordingError(path, "no video streams: not an RGBD recording")
        if _is_kinect(container):
            from glovelabel.readers.kinect import KinectRecording

            return KinectRecording(path, container, registration=registration, intrinsics_file=intrinsics_file,
                                   **kwargs)
        if len(video) == 1:
            from glovelabel.readers.rgbd_mp4 import find_intrinsic_matrix, RGBDMp4Recording

            if pix_fmt(video[0]) not in GRAY16 and find_intrinsic_matrix(path) is not None:
                return RGBDMp4Recording(path, container, registration=registration, **kwargs)
        color_i, depth_i = _pick_streams(path, video)
        return GenericContainerRecording(path, container, color_i, depth_i, intrinsics=intrinsics,
                                         intrinsics_file=intrinsics_file, depth_scale=depth_scale,
                                         registration=registration)
    finally:
        container.close()


def _is_kinect(container) -> bool:
    tags = [stream_tags(s) for s in container.streams]
    has_cal = any("k4a_calibration_file" in t for t in tags)
    titled = {t.get("title", "").upper() for t in tags}
    return has_cal or ({"COLOR", "DEPTH"} <= titled and any(k.startswith("k4a_") for t in tags for k in t))


def _pick_streams(path: Path, video: list) -> tuple[int, int]:
    """Colour and depth stream indices: by title/handler first, then by pixel format."""
    roles = {s.index: stream_role(s) for s in video}
    depth = [s for s in video if roles[s.index] == "depth"] or [s for s in video if pix_fmt(s) in GRAY16]
    if not depth:
        fmts = ", ".join(f"#{s.index} {s.codec_context.name}/{pix_fmt(s)}" for s in video)
        raise RecordingError(path, f"no depth stream (need a gray16le/gray16be stream or one titled DEPTH; "
                             f"found {fmts})")
    d = depth[0]
    if pix_fmt(d) not in GRAY16:
        raise RecordingError(path, f"depth stream #{d.index} is {pix_fmt(d)}, not 16-bit gray (gray16le/gray16be)")
    others = [s for s in video if s.index != d.index]
    color = [s for s in others if roles[s.index] == "color"] or [s for s in others if pix_fmt(s) not in GRAY16]
    if not color:
        raise RecordingError(path, "no colour stream beside the depth stream")
    return color[0].index, d.index
