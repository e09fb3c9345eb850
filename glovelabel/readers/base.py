"""The one frame API every RGBD reader implements (DESIGN §3).

A reader yields :class:`Frame` records whose colour and depth share one pixel grid (the
"common grid"), described by ``Recording.intrinsics``. How each format gets there
(reprojection, resampling) is the reader's business and is recorded in ``source_info``.
"""

from __future__ import annotations

import itertools
import json
import os
import time
from abc import ABC, abstractmethod
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import reduce
from math import gcd
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from glovelabel.camera import I420Planes, Intrinsics, depth_from_uint16, i420_to_rgb
from glovelabel.errors import ConfigError, RecordingError

#: How many leading frames must all lack valid depth before a recording is rejected.
DEPTH_CHECK_FRAMES = 5

#: Default read-ahead: decoding (FFmpeg, OpenCV, LZFSE release the GIL) overlaps with the
#: caller's labelling on the other core. Small, so memory stays at a few frames.
DEFAULT_PREFETCH = 4

#: Registration choices shared by all readers (``auto`` = the format's documented default).
REGISTRATIONS = ("auto", "color", "depth", "color-raw")


@dataclass(frozen=True)
class Frame:
    """One registered RGBD frame, with the raw payloads a reader could hand over as they were.

    ``index`` is the 0-based frame number in the recording's own numbering (containers: from
    the colour timestamp); ``timestamp`` is seconds since the recording's start (the colour
    stream's for containers; NaN where a format has none). Colour and depth share one HxW
    grid (pixels of ``Recording.intrinsics``).

    ``color``: uint8 HxWx3 RGB, or None when the frame carries only ``color_i420`` (read with
    ``ReadOptions(rgb=False)``); :meth:`rgb` always gives the RGB. ``depth``: float32 HxW
    metres, NaN invalid, or None when the frame carries only ``depth_raw`` (read with
    ``ReadOptions(depth_metres=False)``); :meth:`depth_m` always gives the metres.

    Optional raw payloads (None where the reader has none, or the frame was resampled):
    ``depth_raw`` HxW uint16 in ``depth_unit_m`` metres per step, 0 invalid, so that
    ``depth == depth_from_uint16(depth_raw, depth_unit_m)`` (containers); ``color_i420`` the
    decoder's I420 planes whose OpenCV conversion is ``color`` (``(3H/2) x W`` uint8 array or
    :class:`~glovelabel.camera.I420Planes`, BT.601 video range; containers with yuv420p
    colour on the grid); ``color_jpeg`` the recording's own JPEG bytes whose decode is
    ``color`` (Record3D ``.r3d`` on its colour grid).
    """

    index: int
    timestamp: float
    color: np.ndarray | None
    depth: np.ndarray | None
    depth_raw: np.ndarray | None = None
    depth_unit_m: float = 0.0
    color_i420: "np.ndarray | I420Planes | None" = None
    color_jpeg: bytes | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the common grid, pixels."""
        return (self.depth if self.depth is not None else self.depth_raw).shape  # type: ignore[union-attr]

    def rgb(self) -> np.ndarray:
        """The colour, uint8 HxWx3 RGB (converted from ``color_i420`` when ``color`` is None)."""
        if self.color is not None:
            return self.color
        return i420_to_rgb(self.color_i420)  # type: ignore[arg-type]

    def depth_m(self) -> np.ndarray:
        """The depth, float32 HxW metres, NaN invalid (from ``depth_raw`` when ``depth`` is None)."""
        if self.depth is not None:
            return self.depth
        return depth_from_uint16(self.depth_raw, self.depth_unit_m)  # type: ignore[arg-type]

    def resolve(self) -> "Frame":
        """The frame itself (see :meth:`PendingFrame.resolve`)."""
        return self


@dataclass(frozen=True)
class PendingFrame:
    """A decoded frame whose conversion (colour to RGB or planes, depth to the common grid) has
    not run yet: ``resolve()`` runs it and returns the :class:`Frame`; it may run on any thread.
    Readers yield these only when asked (``ReadOptions(defer_convert=True)``), so that a consumer
    with worker threads (ingest) converts there and the decoding thread only decodes. A consumer
    calls ``frame.resolve()`` on whatever :meth:`Recording.frames` yields: a :class:`Frame`
    resolves to itself."""

    index: int
    timestamp: float
    resolve: Callable[[], Frame]


@dataclass(frozen=True)
class ReadOptions:
    """How one :meth:`Recording.frames` pass reads, for consumers with their own threads (ingest).

    The defaults give every consumer RGB and metres. A reader that cannot honour an option
    ignores it (the frames are then those of the default), so a consumer must read the
    payload it gets (:meth:`Frame.rgb`, :meth:`Frame.depth_m` always work). Nothing of these
    stays on the recording after the pass.

    - ``prefetch``: frames decoded ahead in a background thread; None = the recording's
      default (``open_recording(prefetch=)``, else :data:`DEFAULT_PREFETCH`), 0 = decode on
      the consumer's thread.
    - ``defer_convert``: yield :class:`PendingFrame` where the conversion can wait (container
      readers); the consumer calls ``resolve()``, on any thread. The first
      :data:`DEPTH_CHECK_FRAMES` frames come converted (the all-invalid-depth check needs them).
    - ``rgb``: False: a frame whose colour is the decoder's I420 on the common grid carries
      ``color=None`` and ``color_i420`` only (container readers with yuv420p colour; see
      :attr:`Recording.gives_i420`).
    - ``depth_metres``: False: a frame whose depth is the stream's integers on the common grid
      carries ``depth=None`` and ``depth_raw`` + ``depth_unit_m`` only (container readers).
    - ``busy_consumer``: the consumer keeps the cores busy itself: container readers decode
      PNG depth and H.264 colour of at most 640x480 on the reading thread instead of FFmpeg's
      frame threads (same frames; docs/adr/0010-ingest-throughput.md).
    """

    prefetch: int | None = None
    defer_convert: bool = False
    rgb: bool = True
    depth_metres: bool = True
    busy_consumer: bool = False

    def __post_init__(self) -> None:
        if self.prefetch is not None and self.prefetch < 0:
            raise ConfigError(f"prefetch must be >= 0, got {self.prefetch}")


DEFAULT_READ = ReadOptions()


@dataclass(frozen=True)
class DecodeStats:
    """Result of :func:`decode_only`: frames decoded, wall seconds, frames per second."""

    n_frames: int
    seconds: float
    n_skipped: int

    @property
    def fps(self) -> float:
        """Frames per second of wall time."""
        return self.n_frames / self.seconds if self.seconds > 0 else float("inf")


class Recording(ABC):
    """An open RGBD recording; iterate :meth:`frames`. Use as a context manager.

    Attributes: ``path``; ``intrinsics`` (pinhole, pixels, of the common grid); ``fps``
    (None if unknown); ``n_frames`` (None unless known without decoding); ``n_skipped``
    (undecodable packets or frames skipped so far); ``source_info`` (format, streams,
    codecs, depth unit, registration, where the intrinsics came from).
    """

    format_name: str = "?"

    def __init__(self, path: Path):
        self.path = Path(path)
        self.intrinsics: Intrinsics
        self.fps: float | None = None
        self.n_frames: int | None = None
        self.n_skipped = 0
        self.source_info: dict[str, Any] = {"format": self.format_name}
        self._closed = False
        #: (width, height) the native common grid is resized to (the ``scale`` option), or None.
        self._resize_to: tuple[int, int] | None = None
        #: Frames decoded ahead in a background thread when a read does not say (0 = decode in
        #: the caller's thread); set once, by ``open_recording(prefetch=)``.
        self.default_prefetch = DEFAULT_PREFETCH

    @property
    def gives_i420(self) -> bool:
        """Whether frames can carry the decoder's I420 planes on the common grid (``color_i420``,
        the input of the labeller's chroma gate; ``ReadOptions(rgb=False)`` then drops the RGB).
        False here; container readers with yuv420p colour on the grid say True."""
        return False

    # -- the public iterator -------------------------------------------------------------
    def frames(self, start: int = 0, end: int | None = None, every: int = 1,
               options: ReadOptions = DEFAULT_READ) -> Iterator[Frame]:
        """Yield frames with source index in ``range(start, end, every)`` (end None = all), read
        as ``options`` says (:class:`ReadOptions`: the defaults give RGB and metres).

        The first :data:`DEPTH_CHECK_FRAMES` frames are decoded before the first is yielded:
        if none of them has a single valid depth pixel, or nothing in the range decodes at
        all, a :class:`RecordingError` is raised before the caller has consumed anything.
        """
        if self._closed:
            raise RecordingError(self.path, "recording is closed")
        if start < 0 or every < 1 or (end is not None and end < start):
            raise ConfigError(f"frames(start={start}, end={end}, every={every}): need 0 <= start <= end, every >= 1")
        it = self._frames(start, end, every, options)
        if self._resize_to is not None:
            it = self._resized(it, *self._resize_to)
        ahead = self.default_prefetch if options.prefetch is None else options.prefetch
        if ahead > 0:
            it = prefetched(it, ahead)
        return self._checked(it)

    def frames_at(self, indices: Iterable[int]) -> list[Frame]:
        """The frames with these source indices, in index order (an index with no frame is left
        out): a few frames spread over a stretch, as the colour proposal and seeding read them.
        Container readers decode only the packets those frames need (see
        :meth:`keyframe_indices`); the all-invalid-depth check of :meth:`frames` applies."""
        want = sorted({int(i) for i in indices})
        if not want:
            return []
        if self._closed:
            raise RecordingError(self.path, "recording is closed")
        if want[0] < 0:
            raise ConfigError(f"frames_at({want}): frame indices must be >= 0")
        it = self._frames_at(want)
        if self._resize_to is not None:
            it = self._resized(it, *self._resize_to)
        got: dict[int, Frame] = {}
        checked = self._checked(it)
        try:
            for fr in checked:
                if fr.index in want:
                    got[fr.index] = fr.resolve()
                if len(got) == len(want):
                    break
        finally:
            checked.close()
        return [got[i] for i in want if i in got]

    def keyframe_indices(self, start: int, end: int) -> list[int] | None:
        """Source indices in ``[start, end)`` of the frames that decode on their own (colour
        keyframes of an inter-coded stream), found without decoding; None where every frame
        is about as cheap to reach as any other (image folders, intra-only codecs) or the
        reader cannot tell. :meth:`frames_at` on these decodes one frame each instead of
        everything before them."""
        return None

    def _frames_at(self, want: list[int]) -> Iterator[Frame]:
        """Frames that include the sorted source indices ``want`` (others may come too)."""
        step = reduce(gcd, (b - a for a, b in zip(want[:-1], want[1:], strict=True)), 0) or 1
        # every = gcd of the gaps: the reader converts only frames on that lattice
        return self._frames(want[0], want[-1] + 1, step, DEFAULT_READ)

    def set_scale(self, scale: float) -> None:
        """Make the common grid ``scale`` times the native one (colour area-averaged, depth
        nearest); ``intrinsics`` scale with it (fx, fy, cx, cy all by ``scale``)."""
        if not 0 < scale <= 1:
            raise ConfigError(f"{self.path}: scale must be in (0, 1], got {scale}")
        if scale == 1:
            return
        w, h = round(self.intrinsics.width * scale), round(self.intrinsics.height * scale)
        self._resize_to = (w, h)
        self.intrinsics = self.intrinsics.resized(w, h)
        self.source_info["scale"] = scale

    @staticmethod
    def _resized(it: Iterator[Frame], w: int, h: int) -> Iterator[Frame]:
        def resize(f: Frame) -> Frame:
            return Frame(f.index, f.timestamp, color_to_grid(f.rgb(), w, h), depth_to_color_grid(f.depth_m(), w, h))

        for f in it:
            if isinstance(f, PendingFrame):
                yield PendingFrame(f.index, f.timestamp, lambda f=f: resize(f.resolve()))
            else:
                yield resize(f)

    def _checked(self, it: Iterator[Frame]) -> Iterator[Frame]:
        skipped0 = self.n_skipped
        head: list[Frame] = []
        for frame in it:
            head.append(frame.resolve())  # the check needs the depth: these few convert here
            if len(head) >= DEPTH_CHECK_FRAMES:
                break
        if not head and self.n_skipped > skipped0:
            raise RecordingError(self.path, f"no frame could be decoded ({self.n_skipped - skipped0} undecodable "
                                 "packets or frames skipped)")
        if head and not any(_any_valid_depth(f) for f in head):
            raise RecordingError(self.path, f"depth is invalid (0 / NaN) everywhere in the first {len(head)} "
                                 "frame(s): wrong depth stream or depth unit?")
        yield from head
        yield from it

    @abstractmethod
    def _frames(self, start: int, end: int | None, every: int, options: ReadOptions) -> Iterator[Frame]:
        """Format-specific decoding; arguments already validated. ``options``: honour what the
        format can (``prefetch`` is applied by :meth:`frames`), ignore the rest."""

    # -- lifetime ------------------------------------------------------------------------
    def close(self) -> None:
        """Release file handles; further :meth:`frames` calls raise."""
        self._closed = True

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        i = getattr(self, "intrinsics", None)
        size = f"{i.width}x{i.height}" if i else "?"
        return f"<{type(self).__name__} {self.path} {size} fps={self.fps} n_frames={self.n_frames}>"


def prefetched(it: Iterator[Frame], depth: int) -> Iterator[Frame]:
    """Run ``it`` in a daemon thread, ``depth`` items ahead; errors re-raise in the caller.

    Closing the returned generator (``break`` in a for loop) stops the thread, which closes
    ``it`` in its own thread so its ``finally`` blocks (closing the container) still run.
    """
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in it:
                if not put((item, None)):
                    break
        except BaseException as e:  # noqa: BLE001 - handed to the consumer, which re-raises it
            put((None, e))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()
            put((done, None))

    thread = threading.Thread(target=work, name="glovelabel-reader", daemon=True)
    thread.start()
    try:
        while True:
            item, err = q.get()
            if err is not None:
                raise err
            if item is done:
                return
            yield item
    finally:
        stop.set()
        thread.join()


def ordered_map(fn: Callable, items: Iterable, workers: int, name: str,
                ahead: int | None = None) -> Iterator[tuple[Any, Any]]:
    """``(item, fn(item))`` for each of ``items`` in order, ``fn`` running on ``workers`` threads
    at most ``ahead`` (default ``2 * workers``) items ahead; ``items`` is consumed on the calling
    thread (``workers`` 0: everything is). For readers decoding independent frames (JPEG, PNG
    and LZFSE decoders release the GIL) and for ingest's labelling. On any exit, work not started is cancelled and the threads
    are joined; an exception in ``fn`` is raised here."""
    it = iter(items)
    if workers < 1:  # on the calling thread
        for x in it:
            yield x, fn(x)
        return
    pool = ThreadPoolExecutor(workers, thread_name_prefix=name)
    pending: deque = deque()
    try:
        for x in itertools.islice(it, ahead or 2 * workers):
            pending.append((x, pool.submit(fn, x)))
        while pending:
            x, fut = pending.popleft()
            got = fut.result()
            nxt = next(it, _NONE)
            if nxt is not _NONE:
                pending.append((nxt, pool.submit(fn, nxt)))
            yield x, got
    finally:
        for _, fut in pending:
            fut.cancel()
        pool.shutdown(wait=True)


_NONE = object()
#: threads a reader decodes independent frames on (at most one per core; see ordered_map)
DECODE_THREADS = 2


def decode_threads() -> int:
    """How many threads a reader decodes frames on: ``DECODE_THREADS``, at most one per core
    (0, on the consumer's thread, when there is one core or ``DECODE_THREADS`` is 0)."""
    n = min(DECODE_THREADS, os.cpu_count() or 1)
    return n if n > 1 else 0


def _any_valid_depth(frame: Frame) -> bool:
    if frame.depth is None:
        return bool(np.any(frame.depth_raw))
    return bool(np.isfinite(frame.depth).any())


def decode_only(recording: Recording, start: int = 0, end: int | None = None, every: int = 1,
                options: ReadOptions = DEFAULT_READ) -> DecodeStats:
    """Time one pass of :meth:`Recording.frames` that does nothing with the frames.

    With the default ``options`` this is the decode + registration work of a frame as the API
    gives it (RGB, metres), minus labelling.
    """
    t0 = time.perf_counter()
    n = 0
    for _ in recording.frames(start, end, every, options):
        n += 1
    return DecodeStats(n, time.perf_counter() - t0, recording.n_skipped)


def select(index: int, start: int, end: int | None, every: int) -> bool:
    """Whether source frame ``index`` is in ``range(start, end, every)``."""
    return index >= start and (end is None or index < end) and (index - start) % every == 0


# -- intrinsics resolution -----------------------------------------------------------------
def sidecar_paths(path: Path) -> list[Path]:
    """Candidate sidecar files: ``<stem>.intrinsics.json`` beside a file; for a folder
    ``DIR/intrinsics.json`` and ``DIR.intrinsics.json`` beside it."""
    if path.is_dir():
        return [path / "intrinsics.json", path.parent / f"{path.name}.intrinsics.json"]
    return [path.with_name(f"{path.stem}.intrinsics.json")]


def read_intrinsics_json(path: Path) -> dict:
    """Parse a sidecar: {"fx","fy","cx","cy","width","height"} in pixels (optional
    "depth_scale": raw depth units per metre). Raises RecordingError naming the file."""
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise RecordingError(path, "intrinsics file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RecordingError(path, f"not a JSON intrinsics file ({e})") from None
    if not isinstance(d, dict) or not all(k in d for k in ("fx", "fy", "cx", "cy", "width", "height")):
        raise RecordingError(path, "intrinsics JSON needs keys fx, fy, cx, cy, width, height (pixels)")
    try:
        Intrinsics.from_dict(d)
    except (TypeError, ValueError):
        raise RecordingError(path, "intrinsics values must be numbers") from None
    return d


def fit_intrinsics(path: Path, intr: Intrinsics, width: int, height: int, what: str) -> Intrinsics:
    """``intr`` converted to a ``width`` x ``height`` image; the aspect ratio must match."""
    if (intr.width, intr.height) == (width, height):
        return intr
    if intr.width <= 0 or intr.height <= 0 or abs(intr.width / intr.height - width / height) > 0.01:
        raise RecordingError(path, f"{what} are for {intr.width}x{intr.height} but the colour images are "
                             f"{width}x{height} (different aspect ratio)")
    return intr.resized(width, height)


def resolve_intrinsics(path: Path, width: int, height: int, *, from_recording: Intrinsics | None,
                       intrinsics: Intrinsics | str | None, intrinsics_file: Path | None) -> tuple[Intrinsics, str]:
    """Intrinsics at colour resolution ``width`` x ``height`` and where they came from.

    Priority (DESIGN §3): recording metadata > sidecar / ``intrinsics_file`` > the CLI
    ``intrinsics`` ("fx,fy,cx,cy" in pixels at colour resolution, or an Intrinsics).
    """
    if from_recording is not None:
        return fit_intrinsics(path, from_recording, width, height, "recording intrinsics"), "recording"
    files = [Path(intrinsics_file)] if intrinsics_file is not None else sidecar_paths(path)
    for f in files:
        if intrinsics_file is not None or f.is_file():
            d = read_intrinsics_json(f)
            return fit_intrinsics(f, Intrinsics.from_dict(d), width, height, "intrinsics"), f"sidecar:{f}"
    if isinstance(intrinsics, Intrinsics):
        return fit_intrinsics(path, intrinsics, width, height, "--intrinsics"), "argument"
    if isinstance(intrinsics, str):
        return Intrinsics.parse(intrinsics, width, height), "argument"
    raise RecordingError(path, f"no intrinsics: none in the recording and no sidecar {files[0].name}; pass "
                         "--intrinsics fx,fy,cx,cy (pixels at colour resolution) or --intrinsics-file")


def sidecar_depth_scale(path: Path, intrinsics_file: Path | None) -> float | None:
    """``depth_scale`` from the sidecar (raw units per metre), if it has one."""
    files = [Path(intrinsics_file)] if intrinsics_file is not None else sidecar_paths(path)
    for f in files:
        if f.is_file():
            v = read_intrinsics_json(f).get("depth_scale")
            return None if v is None else float(v)
    return None


def check_registration(path: Path, registration: str, allowed: tuple[str, ...]) -> str:
    """Validate a ``registration`` choice for a format; returns it."""
    if registration not in allowed:
        raise ConfigError(f"{path}: registration {registration!r} is not available for this format "
                          f"(choose from {', '.join(allowed)})")
    return registration


def depth_to_color_grid(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """Nearest-neighbour resize of float32 depth (metres, NaN kept) to ``width`` x ``height``.

    Nearest, not linear: interpolating across a depth edge invents surfaces in mid-air.
    """
    import cv2

    if depth.shape == (height, width):
        return depth
    return cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)


def color_to_grid(color: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-average resize of uint8 RGB to ``width`` x ``height`` (downsampling without aliasing)."""
    import cv2

    if color.shape[:2] == (height, width):
        return color
    interp = cv2.INTER_AREA if width < color.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(color, (width, height), interpolation=interp)
