"""Multi-stream containers (.mov/.mp4/.mkv) read with PyAV: one colour + one 16-bit depth stream.

Layout (the project's own ``glovelabel synth`` output and any recorder that follows it):
a colour video stream (title/handler COLOR, any codec) and a gray16le/gray16be depth stream
(title/handler DEPTH; rawvideo, FFV1 or PNG), depth in millimetres unless the metadata key
``depth_unit_m`` says otherwise, intrinsics as the metadata key ``intrinsics`` (JSON
{"fx","fy","cx","cy","width","height"}, pixels). Colour and depth frames are paired by
presentation time. :class:`ContainerRecording` is also the base of the Azure Kinect and
Record3D RGBD mp4 readers; which reader opens a file is decided in
:mod:`glovelabel.readers.sniff`.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from glovelabel.camera import Intrinsics, depth_from_uint16
from glovelabel.errors import RecordingError
from glovelabel.readers.av_util import (
    GRAY16,
    codec_intra_only,
    decoded_frames,
    frame_gray16,
    frame_i420_planes,
    frame_rgb_i420,
    is_i420,
    open_av,
    pix_fmt,
    stream_role,
    stream_tags,
)
from glovelabel.readers.base import (
    DEFAULT_READ,
    Frame,
    PendingFrame,
    ReadOptions,
    Recording,
    check_registration,
    color_to_grid,
    depth_to_color_grid,
    resolve_intrinsics,
    select,
    sidecar_depth_scale,
)

#: Depth codecs whose every frame decodes on its own (so undecoded packets cost nothing later).
INTRA_DEPTH_CODECS = frozenset({"png", "rawvideo", "tiff"})
#: frames(start=N) seeks instead of decoding from the beginning when N is at least this.
SEEK_MIN_FRAMES = 60
#: Pairing tolerance when the frame rate is unknown, seconds.
DEFAULT_PAIR_TOLERANCE_S = 0.02
#: H.264 colour up to this many pixels is decoded on the reading thread with
#: ``ReadOptions(busy_consumer=True)``: the size measured (docs/adr/0010-ingest-throughput.md);
#: larger colour keeps FFmpeg's threads, lest one thread become the limit.
_SMALL_COLOUR_PX = 640 * 480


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


class ContainerRecording(Recording):
    """PyAV decode of a colour and a depth stream, paired by presentation time.

    Subclasses set ``_color_index``, ``_depth_index`` and implement :meth:`_convert` (or
    :meth:`_make_frame`, to hand over raw payloads and honour :class:`ReadOptions`).
    """

    _color_index: int
    _depth_index: int

    def __init__(self, path: Path):
        super().__init__(path)
        #: (end, scan, at end of file) of the last :meth:`_colour_scan`, or None
        self._scan_cache: tuple[int, dict | None, bool] | None = None
        #: whether the colour codec is intra-only, once known
        self._intra: bool | None = None

    def _convert(self, color_frame, depth_frame) -> tuple[np.ndarray, np.ndarray]:
        """(uint8 HxWx3 RGB, float32 HxW metres NaN-invalid) on the common grid."""
        raise NotImplementedError

    def _make_frame(self, index: int, timestamp: float, color_frame, depth_frame, options: ReadOptions) -> Frame:
        """The :class:`Frame` of a decoded pair. Runs on the decoding thread, or on a consumer's
        worker (``options.defer_convert``): it reads only state set up when the recording was
        opened. This default converts with :meth:`_convert` and ignores ``rgb``/``depth_metres``."""
        color, depth = self._convert(color_frame, depth_frame)
        return Frame(index, timestamp, color, depth)

    def _pair_tolerance(self) -> float:
        return 0.5 / self.fps if self.fps else DEFAULT_PAIR_TOLERANCE_S

    def _colour_scan(self, end: int) -> dict[int, tuple[float, bool]] | None:
        """{source index: (colour time s, keyframe)} for the colour packets before index ``end``,
        from one demux pass without decoding (cached), or None when packet-level selection is
        not safe: no frame rate or start time, or packets whose times, rounded to frames, are
        not exactly 0, 1, 2, ... in decode order (gaps, variable rate, B-frame reordering)."""
        cached = self._scan_cache
        if cached is not None and (cached[0] >= end or cached[2]):
            return cached[1]
        if self.fps is None:
            return None
        container = open_av(self.path)
        try:
            cs = container.streams[self._color_index]
            self._intra = codec_intra_only(cs)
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
        if self._intra is None:
            container = open_av(self.path)
            try:
                self._intra = codec_intra_only(container.streams[self._color_index])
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
        return self._decode(want[0], want[-1] + 1, 1, DEFAULT_READ, seek=False, plan=plan)

    def _frames(self, start: int, end: int | None, every: int, options: ReadOptions) -> Iterator[Frame]:
        if start >= SEEK_MIN_FRAMES and self.fps is not None:
            it = self._decode(start, end, every, options, seek=True)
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
        yield from self._decode(start, end, every, options, seek=False)

    @staticmethod
    def _first_selected(start: int, end: int | None, every: int) -> int | None:
        return start if end is None or start < end else None

    def _decode(self, start: int, end: int | None, every: int, options: ReadOptions, seek: bool,
                plan: "_PacketPlan | None" = None) -> Iterator[Frame]:
        """Frames in ``range(start, end, every)`` (and in ``plan.want`` with a plan), decoded from
        the start of the file or, with ``seek``, from the keyframe before ``start``."""
        container = open_av(self.path)
        try:
            cs = container.streams[self._color_index]
            ds = container.streams[self._depth_index]
            skip_depth = self._skips_depth(ds, every, plan)
            self._set_threads(cs, ds, options.busy_consumer, slice_depth=skip_depth and plan is None)
            # Time zero is the colour stream's start, so numbering is the same with or without a seek.
            t0 = float(cs.start_time * cs.time_base) if cs.start_time is not None else None
            if seek and not self._seek(container, cs, t0, start):
                return

            def chosen(j: int) -> bool:
                return select(j, start, end, every) and (plan is None or j in plan.want)

            pairs = _Pairing(self, self._pair_tolerance(), t0, skip_depth)
            skip = self._unneeded_packets(pairs, start, end, every, plan)
            packets = container.demux(cs, ds)
            if plan is not None:
                packets = plan.until_past(packets, self._color_index, self._depth_index, pairs.tol)
            seen = [0, None]  # colour frames decoded, the last one's time (s)
            for packet, f in decoded_frames(self, packets, skip, flush=plan is not None):
                if f.time is None:
                    self.n_skipped += 1
                    continue
                if packet.stream.index == self._color_index:
                    seen[0] += 1
                    seen[1] = float(f.time)
                    pairs.add_colour(f, chosen)
                else:
                    pairs.add_depth(f)
                for idx, ts, cf, df in pairs.matched(chosen):
                    yield self._frame_or_pending(idx, ts, cf, df, options)
                # Every later colour frame has an ordinal >= this: nothing left to select.
                if end is not None and pairs.next_ordinal() >= end:
                    return
            pairs.count_unpaired()
            if plan is None:
                self._note_truncation(cs, t0, seen[0] if not seek else None, seen[1])
        finally:
            container.close()

    def _note_truncation(self, cs, t0: float | None, n_colour: int | None, last_s: float | None) -> None:
        """After a read to the end of the file: mark ``source_info["truncated"]`` when the colour
        stream stopped short of what its header promises (a frame count, or a duration: a
        Matroska file cut mid-stream still opens and decodes its first part without an error).
        ``n_colour``: colour frames decoded from the start (None after a seek)."""
        promised = int(cs.frames or 0)
        if n_colour is not None and promised and n_colour < promised:
            self.source_info["truncated"] = True
            self.source_info["truncation"] = f"{n_colour} of the {promised} colour frames its header lists decoded"
            return
        duration = _stream_duration_s(cs)
        if duration is None or self.fps is None:
            return
        got = 0.0 if last_s is None else last_s - (t0 or 0.0) + 1.0 / self.fps
        if got < duration - 2.0 / self.fps:
            self.source_info["truncated"] = True
            self.source_info["truncation"] = f"frames end at {got:.2f} s of the {duration:.2f} s its header lists"

    def _frame_or_pending(self, idx: int, ts: float, cf, df, options: ReadOptions) -> "Frame | PendingFrame":
        if options.defer_convert:
            return PendingFrame(idx, ts, partial(self._make_frame, idx, ts, cf, df, options))
        return self._make_frame(idx, ts, cf, df, options)

    def _skips_depth(self, ds, every: int, plan: "_PacketPlan | None") -> bool:
        """Whether depth packets that no selected colour frame can pair with go undecoded.

        Only for intra-only depth codecs, and (without a plan) from ``every`` 6 up: with a
        margin of one frame either side for timestamp jitter, 3 of every N depth frames are
        still decoded, on one thread, which does not pay below that (measurements:
        docs/adr/0007-readers-and-registration.md)."""
        intra = ds.codec_context.name in INTRA_DEPTH_CODECS
        if plan is not None:
            return intra
        return every >= 6 and self.fps is not None and intra

    @staticmethod
    def _set_threads(cs, ds, busy_consumer: bool, slice_depth: bool) -> None:
        """Decoder threading: frame threads for both streams while the caller converts, except
        (``busy_consumer``) PNG depth and small H.264 colour, decoded on the reading thread
        (the consumer's threads keep the cores busy); FFV1 keeps its slice threads, which it
        needs. ``slice_depth``: a frame-threaded decoder hands a frame out only after more packets
        went in, so with the next ones skipped a selected depth frame would wait for the end of
        the file."""
        cs.thread_type = "AUTO"
        ds.thread_type = "AUTO"
        if busy_consumer:
            if ds.codec_context.name == "png":
                ds.thread_count = 1
            if cs.codec_context.name == "h264" and \
                    0 < cs.codec_context.width * cs.codec_context.height <= _SMALL_COLOUR_PX:
                cs.thread_count = 1
        if slice_depth:
            ds.thread_type = "SLICE"

    def _seek(self, container, cs, t0: float | None, start: int) -> bool:
        """Land on the keyframe before the frame ahead of ``start``; False when there are no
        times to seek by (the caller then yields nothing and decodes from 0)."""
        if t0 is None or self.fps is None:
            return False
        target = t0 + (start - 1) / self.fps
        container.seek(int(target / cs.time_base), stream=cs, backward=True, any_frame=False)
        return True

    def _unneeded_packets(self, pairs: "_Pairing", start: int, end: int | None, every: int,
                          plan: "_PacketPlan | None") -> Callable:
        """``skip(packet)``: True for a packet no selected frame needs (not decoded at all)."""
        fps, tol = self.fps, pairs.tol

        def ordinal(packet) -> int:
            return round((float(packet.pts * packet.time_base) - pairs.t0) * fps)

        def skip(packet) -> bool:
            if packet.pts is None or pairs.t0 is None:
                return False
            if plan is not None and packet.stream.index == self._color_index:
                return ordinal(packet) not in plan.colour
            if not (pairs.skip_depth and packet.stream.index == self._depth_index and packet.is_keyframe):
                return False
            if plan is not None:  # exactly the depth that pairs with a wanted colour time
                td = float(packet.pts * packet.time_base)
                return not any(abs(tc - td) <= tol for tc in plan.colour_times)
            k = ordinal(packet)
            return not any(select(j, start, end, every) for j in (k - 1, k, k + 1))

        return skip


class _Pairing:
    """Colour and depth frames of one decode, paired by presentation time (within ``tol`` s).

    Colour frames are numbered by time (``t0``: the colour stream's start), so a dropped
    packet leaves a gap instead of renumbering everything after it; numbers never go
    backwards or repeat. Unpaired frames are counted in the recording's ``source_info``.
    ``skip_depth``: depth packets are being skipped on purpose (:meth:`ContainerRecording.
    _skips_depth`), so only selected colour frames wait for a partner and the neighbours
    decoded for the margin are not counted as unpaired.
    """

    def __init__(self, rec: ContainerRecording, tol: float, t0: float | None, skip_depth: bool):
        self.rec, self.tol, self.t0, self.skip_depth = rec, tol, t0, skip_depth
        self.cq: deque = deque()  # (colour ordinal, time s, frame)
        self.dq: deque = deque()  # (time s, frame)
        self.c_ord = 0

    def add_colour(self, f, chosen: Callable[[int], bool]) -> None:
        if self.t0 is None:
            self.t0 = f.time
        if self.rec.fps:
            self.c_ord = max(self.c_ord, round((f.time - self.t0) * self.rec.fps))
        if not self.skip_depth or chosen(self.c_ord):
            self.cq.append((self.c_ord, f.time, f))
        self.c_ord += 1

    def add_depth(self, f) -> None:
        self.dq.append((f.time, f))

    def matched(self, chosen: Callable[[int], bool]) -> Iterator[tuple[int, float, object, object]]:
        """(index, timestamp s, colour frame, depth frame) of each chosen pair now complete."""
        cq, dq = self.cq, self.dq
        while cq and dq:
            idx, tc, cf = cq[0]
            td, df = dq[0]
            if abs(tc - td) <= self.tol:
                cq.popleft()
                dq.popleft()
                if chosen(idx):
                    yield idx, float(tc - (self.t0 or 0.0)), cf, df
            elif tc < td:  # a colour frame without depth: drop it, depth may match the next
                cq.popleft()
                self._count("unpaired_color", 1)
            else:
                dq.popleft()
                if not self.skip_depth:
                    self._count("unpaired_depth", 1)

    def next_ordinal(self) -> int:
        """The lowest number a colour frame still to come (or waiting) can have."""
        return self.cq[0][0] if self.cq else self.c_ord

    def count_unpaired(self) -> None:
        """Count the frames left over at the end (one stream had a frame more)."""
        for key, q in (("unpaired_color", self.cq), ("unpaired_depth", () if self.skip_depth else self.dq)):
            if q:
                self._count(key, len(q))

    def _count(self, key: str, n: int) -> None:
        self.rec.source_info[key] = self.rec.source_info.get(key, 0) + n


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
                                        "; if depth is aligned at lower resolution, open it from Python "
                                        "with open_recording(path, registration='color') (upsample depth) "
                                        "or 'depth' (downsample colour): the CLI has no option for this"))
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

    def _make_frame(self, index: int, timestamp: float, color_frame, depth_frame, options: ReadOptions) -> Frame:
        """The frame with the stream's uint16 depth when it is on the grid unchanged, and the
        decoder's I420 planes when the colour is; ``options.rgb`` / ``depth_metres`` False
        leave out the RGB / metres those payloads make redundant."""
        w, h = self._grid
        same_c = (color_frame.height, color_frame.width) == (h, w)
        if not options.rgb and same_c and is_i420(color_frame):
            color, i420 = None, frame_i420_planes(color_frame)
        else:
            color, i420 = frame_rgb_i420(color_frame)
            color = color_to_grid(color, w, h)
        raw = frame_gray16(depth_frame)
        same = raw.shape == (h, w)
        depth = None if same and not options.depth_metres else \
            depth_to_color_grid(depth_from_uint16(raw, self._unit_m), w, h)
        return Frame(index, timestamp, color, depth, (raw if same else None), (self._unit_m if same else 0.0),
                     (i420 if same_c else None))


def pick_streams(path: Path, video: list) -> tuple[int, int]:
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


def _stream_duration_s(stream) -> float | None:
    """A stream's duration in seconds from its header: the stream's own duration, or the
    Matroska ``DURATION`` tag (``HH:MM:SS.nnnnnnnnn``); None when neither is there."""
    if stream.duration and stream.time_base:
        return float(stream.duration * stream.time_base)
    tag = {str(k).lower(): str(v) for k, v in dict(stream.metadata).items()}.get("duration")
    if not tag:
        return None
    try:
        h, m, sec = tag.split(":")
        return int(h) * 3600 + int(m) * 60 + float(sec)
    except ValueError:
        return None
