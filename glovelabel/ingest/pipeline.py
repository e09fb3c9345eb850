"""The frame pipeline: the recording's frames -> labels + shard chunks, on a pool of threads.

Decoding (PyAV / cv2 / LZFSE, which release the GIL while they decode) runs on the calling
thread, which also writes; labelling + encoding (cv2 labels, then the shard chunks: deflate
of depth and labels, JPEG of the colour; all release the GIL) run on ``label_workers``
threads, at most :func:`~glovelabel.ingest.options.queue_depth` frames ahead, and come back in
source order. :func:`read_options` is where ingest says how the reader should hand frames over.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from glovelabel.ingest.options import _QUEUE_DEPTH, IngestOptions, label_workers, queue_depth
from glovelabel.ingest.plan import Segments
from glovelabel.ingest.seeding import check_frame
from glovelabel.label import Labeller
from glovelabel.readers import Frame, PendingFrame, ReadOptions, Recording
from glovelabel.readers.base import ordered_map
from glovelabel.shards import DIRECT_COMPRESSIONS, FrameEncoder, depth_to_raw

#: What the pipeline yields per frame: (source index, (height, width) pixels, the frame as
#: ``FrameEncoder.encode`` made it, for ``ShardWriter.append_encoded``).
Labelled = tuple[int, tuple[int, int], object]


def read_options(opts: IngestOptions) -> ReadOptions:
    """How ingest reads: every choice here changes where work runs or what is skipped, never the
    labels or the shard bytes (each is tested against the plain read; docs/adr/0010)."""
    return ReadOptions(
        # the labelling pool's queue is the read-ahead: one hand-off fewer than a prefetch thread
        prefetch=0 if opts.threads else None,
        # the decoding thread (which also writes) only decodes: conversions run on the pool
        defer_convert=True,
        # labels and the review JPEG come from the decoder's I420 planes (same result)
        rgb=opts.color_format == "raw",
        # labels come from the stream's integers (same labels), stored as they are
        depth_metres=False,
        # the pool keeps the cores busy; with lzf/gzip HDF5 compresses on the writing thread,
        # and decoding there too would make it the limit
        busy_consumer=opts.threads and opts.compression in DIRECT_COMPRESSIONS,
    )


def start_labeller(labeller: Labeller, rec: Recording, adapt: bool) -> Labeller:
    """``labeller``, its chroma gate being built on a thread when the frames will carry I420
    planes: the first frames decode meanwhile and do not wait for it (same labels without)."""
    if rec.gives_i420 and not adapt:
        labeller.start_chroma_gate()
    return labeller


class FrameLabeller:
    """Labels and encodes one frame; called on the pool's threads.

    Everything heavy per frame happens here, off the writing thread, in calls that release the
    GIL: the deferred conversion, labelling, depth to uint16, deflate, JPEG. Frames are labelled
    independently unless temporal/adaptive labelling carries state (then there is one worker).
    """

    def __init__(self, path: Path, labeller: Labeller, opts: IngestOptions, segments: Segments):
        self.path, self.labeller, self.opts, self.segments = path, labeller, opts, segments
        self._segment: int | None = None
        self._encoder: FrameEncoder | None = None  # made for the first frame's size
        self._lock = threading.Lock()

    def __call__(self, frame: "Frame | PendingFrame") -> Labelled:
        fr = frame.resolve()
        check_frame(self.path, fr)
        # temporal/adaptive state restarts at each segment so a resumed segment is labelled
        # exactly as in an uninterrupted run
        seg = self.segments.index_of(fr.index)
        if seg != self._segment:
            self.labeller.reset()
            self._segment = seg
        raw, unit, i420 = fr.depth_raw, fr.depth_unit_m, fr.color_i420
        # i420 lets the labeller skip the HSV test where no glove can be
        lab, quality = self.labeller.label_with_quality(fr.color, fr.depth, i420=i420) if fr.depth is not None \
            else self.labeller.label_with_quality(fr.color, raw, unit, i420=i420)
        if raw is None or unit != self.opts.depth_unit_m:  # the stream's integers are in another unit
            raw = depth_to_raw(fr.depth_m(), self.opts.depth_unit_m)
        return fr.index, fr.shape, self._encoder_for(fr).encode(
            raw, lab, fr.color, fr.index, fr.timestamp, where=self.path, color_i420=i420, color_jpeg=fr.color_jpeg,
            quality=quality)

    def _encoder_for(self, fr: Frame) -> FrameEncoder:
        if self._encoder is None:
            with self._lock:
                if self._encoder is None:
                    h, w = fr.shape
                    self._encoder = FrameEncoder(h, w, color_format=self.opts.color_format,
                                                 compression=self.opts.compression,
                                                 depth_unit_m=self.opts.depth_unit_m)
        return self._encoder


def labelled_frames(rec: Recording, label_one: FrameLabeller, opts: IngestOptions, segments: Segments,
                    first: int) -> Iterator[Labelled]:
    """The labelled frames of ``range(first, segments.end, opts.every)`` in source order, from
    ``label_one`` on the pool (``opts.threads``) or on this thread. Closing the iterator
    cancels queued frames, joins the label threads and closes the reader."""
    if segments.end is not None and first >= segments.end:
        return  # every segment is already complete (killed before the run record)
    frames = rec.frames(start=first, end=segments.end, every=opts.every, options=read_options(opts))
    try:
        if opts.threads:
            yield from _pipelined(frames, label_one, label_workers(opts),
                                  queue_depth(rec.intrinsics.width, rec.intrinsics.height))
        else:
            for fr in frames:
                yield label_one(fr)
    finally:
        frames.close()


def _pipelined(source: Iterator, fn: Callable, workers: int = 1, ahead: int = _QUEUE_DEPTH) -> Iterator:
    """Yield ``fn(x)`` for x in ``source`` in source order: ``source`` runs on the calling thread
    (which also consumes the results), ``fn`` on a pool of ``workers`` threads (``fn`` must then
    be safe to call concurrently), at most ``ahead`` frames in flight.

    Decoding and writing share the calling thread, so a frame needs no hand-off between them
    (a separate decode thread cost CPU for no more frames/s: docs/adr/0010). An exception in
    ``fn`` is re-raised here; on any exit, work not started is cancelled.
    """
    for _, out in ordered_map(fn, source, max(1, workers), "ingest-label", ahead=ahead):
        yield out


@contextmanager
def opencv_single_threaded(enabled: bool) -> Iterator[None]:
    """OpenCV on one thread inside (``enabled``), its thread count restored after: the pipeline's
    stages already keep the cores busy, and OpenCV's own worker threads on top cost CPU in
    synchronisation for no wall-time gain (docs/adr/0010)."""
    import cv2

    before = cv2.getNumThreads()
    if enabled:
        cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)
