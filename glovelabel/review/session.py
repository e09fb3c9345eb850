"""The review session: every frame of the shards under review, the cursor, the filter and the
order (frame order or most suspicious first), verdicts, label edits with undo/redo, carrying an
edit to neighbouring frames, accepting a stable run, re-seeding the colour model and
re-labelling unreviewed frames. No Textual: the app (:mod:`glovelabel.review.app`) is a view
of this object, and the tests drive it directly too.

Status rules: a label edit by a person marks the frame ``edited`` (as
:meth:`glovelabel.shards.Shard.set_labels` does); accepting an edited frame keeps it
``edited``, any other accepted frame is ``accepted``; a rejection keeps the labels and records a
reason digit (0: none given); reset to the auto label makes the frame ``unreviewed`` again.
Every change is in the shard's journal (fsync'd) before the method returns.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from glovelabel import masks
from glovelabel.errors import InputError
from glovelabel.review.history import Change, FrameRef, FrameState, History, Packed, Step
from glovelabel.review.store import ShardState
from glovelabel.review.suspicion import HandStats, Suspicion, frame_stats, score_frames, smooth_step
from glovelabel.shards import Status

ORDERS = ("frame", "suspicion")
TOOLS = ("brush", "eraser", "fill", "blob", "grabcut")
Progress = Callable[[int, int], None]


@dataclass
class ToolState:
    """The active tool, the class it paints (0 background, 1 left, 2 right), brush radius in
    pixels of the frame, and whether a hand's brush may overwrite the other hand."""

    tool: str = "brush"
    cls: int = masks.LEFT
    radius: int = 6
    overwrite: bool = False


@dataclass
class CarryPreview:
    """An edit of ``source`` carried to other frames: per target, its new labels and how many
    pixels change. Apply with :meth:`ReviewSession.apply_carry`."""

    source: FrameRef
    targets: list[tuple[FrameRef, np.ndarray, int]]


@dataclass
class _Stroke:
    labels: np.ndarray
    last: tuple[int, int]
    erase: bool


class ReviewSession:
    """Review of the shards at ``paths`` (shard files, in order). ``read_only`` opens them all
    read-only; ``fsync=False`` skips the journal's fsync (benchmarks of the rest only)."""

    def __init__(self, paths: Sequence[str | Path], *, read_only: bool = False, fsync: bool = True,
                 reasons: dict[int, str] | None = None, clock: Callable[[], float] = time.monotonic):
        self.shards: list[ShardState] = []
        try:
            for p in paths:
                self.shards.append(ShardState(p, read_only=read_only, fsync=fsync, reasons=reasons))
        except BaseException:
            self.close(merge=False)
            raise
        if not self.shards:
            raise InputError(None, "no shards to review")
        self.frames = [FrameRef(s, i) for s, st in enumerate(self.shards) for i in range(st.n_frames)]
        if not self.frames:
            raise InputError(self.shards[0].path, "the shards hold no frames")
        self._pos = {ref: k for k, ref in enumerate(self.frames)}
        self.history = History()
        self.tool = ToolState()
        self.filter: frozenset[int] | None = None
        self.order = "frame"
        self._order = list(range(len(self.frames)))
        self._suspicion: dict[FrameRef, Suspicion] = {}
        self._stats: dict[FrameRef, tuple[HandStats, HandStats]] = {}
        self._ingest_flags: dict[int, list | None] = {}  # shard -> frame_flags of its quality rows
        self.verdict_times: list[float] = []
        self.last_rejected: FrameRef | None = None
        self._stroke: _Stroke | None = None
        self._clock = clock
        self.position = self._resume_position()

    # -- frames -------------------------------------------------------------------------------
    def _resume_position(self) -> int:
        with_cursor = [(st.cursor_time, s, st.cursor) for s, st in enumerate(self.shards) if st.cursor is not None]
        if with_cursor:
            _, s, i = max(with_cursor)
            ref = FrameRef(s, min(i, self.shards[s].n_frames - 1))
            return self._pos[ref]
        for k, ref in enumerate(self.frames):
            if self.status(ref) == Status.UNREVIEWED:
                return k
        return 0

    @property
    def read_only(self) -> bool:
        return all(st.read_only for st in self.shards)

    @property
    def current(self) -> FrameRef:
        return self.frames[self.position]

    def state(self, ref: FrameRef | None = None) -> ShardState:
        return self.shards[(ref or self.current).shard]

    def labels(self, ref: FrameRef | None = None) -> np.ndarray:
        ref = ref or self.current
        if self._stroke is not None and ref == self.current:
            return self._stroke.labels
        return self.state(ref).labels(ref.index)

    def auto_labels(self, ref: FrameRef | None = None) -> np.ndarray:
        ref = ref or self.current
        return self.state(ref).auto_labels(ref.index)

    def prefetch(self, ref: FrameRef) -> None:
        """Read frame ``ref``'s colour and labels into the cache and compute its suspicion
        statistics (safe on another thread)."""
        st = self.state(ref)
        st.colour(ref.index)
        st.labels(ref.index)
        self.stats(ref)

    def colour(self, ref: FrameRef | None = None) -> np.ndarray | None:
        ref = ref or self.current
        return self.state(ref).colour(ref.index)

    def depth(self, ref: FrameRef | None = None) -> np.ndarray:
        ref = ref or self.current
        return self.state(ref).depth(ref.index)

    def status(self, ref: FrameRef | None = None) -> Status:
        ref = ref or self.current
        return Status(int(self.state(ref).status[ref.index]))

    def reason(self, ref: FrameRef | None = None) -> int:
        ref = ref or self.current
        return int(self.state(ref).reason[ref.index])

    def neighbour(self, ref: FrameRef, step: int) -> FrameRef | None:
        """The frame ``step`` frames away in the same shard, or None past its ends."""
        i = ref.index + step
        return FrameRef(ref.shard, i) if 0 <= i < self.shards[ref.shard].n_frames else None

    # -- moving -------------------------------------------------------------------------------
    def _matches(self, ref: FrameRef) -> bool:
        return self.filter is None or int(self.status(ref)) in self.filter

    def _goto(self, pos: int) -> None:
        self.cancel_stroke()
        self.position = pos
        ref = self.current
        self.state(ref).note_cursor(ref.index)

    def _move(self, step: int, want: Callable[[FrameRef], bool], wrap: bool = False) -> bool:
        order = self._order
        at = order.index(self.position)
        n = len(order)
        for k in range(1, n if wrap else n):
            j = at + step * k
            if wrap:
                j %= n
            elif not 0 <= j < n:
                return False
            if want(self.frames[order[j]]):
                self._goto(order[j])
                return True
        return False

    def next(self) -> bool:
        """To the next frame (in the current order) that the filter shows; False at the end."""
        return self._move(1, self._matches)

    def prev(self) -> bool:
        return self._move(-1, self._matches)

    def next_unreviewed(self) -> bool:
        """To the next unreviewed frame, wrapping around; False when none is left."""
        return self._move(1, lambda r: self.status(r) == Status.UNREVIEWED, wrap=True)

    def jump(self, number: int) -> None:
        """To frame ``number`` (1-based, counted over all shards in order)."""
        if not 1 <= number <= len(self.frames):
            raise InputError(None, f"frame {number} is outside 1..{len(self.frames)}")
        self._goto(number - 1)

    def set_filter(self, statuses: Iterable[Status | int] | None) -> None:
        """Show only frames with these statuses (None: all). The cursor stays if its frame still
        shows, else moves to the next one that does."""
        self.filter = None if statuses is None else frozenset(int(s) for s in statuses)
        if not self._matches(self.current) and not self.next():
            self.prev()

    def set_order(self, order: str, progress: Progress | None = None) -> None:
        """``"frame"`` (shard then frame order) or ``"suspicion"`` (most suspicious first)."""
        if order not in ORDERS:
            raise ValueError(f"order must be one of {ORDERS}")
        self.order = order
        if order == "frame":
            self._order = list(range(len(self.frames)))
        else:
            scores = self.suspicion_scores(progress)
            self._order = sorted(range(len(self.frames)), key=lambda k: (-scores[self.frames[k]].score, k))
            self._goto(self._order[0])

    def order_position(self) -> tuple[int, int]:
        """(1-based place of the cursor in the current order, frames the filter shows)."""
        shown = [k for k in self._order if self._matches(self.frames[k])]
        place = shown.index(self.position) + 1 if self.position in shown else 0
        return place, len(shown)

    # -- suspicion ----------------------------------------------------------------------------
    def stats(self, ref: FrameRef) -> tuple[HandStats, HandStats]:
        st = self._stats.get(ref)
        if st is None:
            st = self._stats[ref] = frame_stats(self.state(ref).labels(ref.index))
        return st

    def suspicion_scores(self, progress: Progress | None = None) -> dict[FrameRef, Suspicion]:
        """Every frame's :class:`Suspicion` (reads all label maps once; ``progress(done, total)``)."""
        total = len(self.frames)
        for k, ref in enumerate(self.frames):
            self.stats(ref)
            if progress is not None:
                progress(k + 1, total)
        for s, st in enumerate(self.shards):
            refs = [FrameRef(s, i) for i in range(st.n_frames)]
            scores = score_frames([self._stats[r] for r in refs], (st.shard.height, st.shard.width),
                                  self._quality_flags(s))
            for ref, sus in zip(refs, scores, strict=True):
                self._suspicion[ref] = sus
        return dict(self._suspicion)

    def _quality_flags(self, s: int) -> list | None:
        """Per frame of shard ``s``: the ingest's quality findings as suspicion terms
        (glovelabel.quality.frame_flags; the rows read once per session), for frames still
        unreviewed (an edit or a decision supersedes what ingest saw); None for a shard
        without quality rows."""
        from glovelabel.quality import frame_flags

        st = self.shards[s]
        if s not in self._ingest_flags:
            q = st.shard.quality()
            self._ingest_flags[s] = None if q is None else frame_flags(q, st.shard.source_index)
        flags = self._ingest_flags[s]
        if flags is None:
            return None
        return [f if int(st.status[i]) == int(Status.UNREVIEWED) else [] for i, f in enumerate(flags)]

    def suspicion(self, ref: FrameRef | None = None) -> Suspicion:
        """One frame's suspicion against its neighbours (from the current labels)."""
        ref = ref or self.current
        refs = [r for r in (self.neighbour(ref, -1), ref, self.neighbour(ref, 1)) if r is not None]
        st = self.shards[ref.shard].shard
        flags = self._quality_flags(ref.shard)  # as the queue sees them (suspicion_scores)
        extra = None if flags is None else [flags[r.index] for r in refs]
        return score_frames([self.stats(r) for r in refs], (st.height, st.width), extra)[refs.index(ref)]

    # -- changing (every change is one undoable step) -----------------------------------------
    def _frame_state(self, ref: FrameRef, with_labels: bool) -> FrameState:
        st = self.state(ref)
        labels = Packed.of(st.labels(ref.index)) if with_labels else None
        return FrameState(labels, int(st.status[ref.index]), int(st.reason[ref.index]), ref.index in st.auto_over)

    def _put(self, ref: FrameRef, fs: FrameState) -> None:
        labels = fs.labels.unpack() if fs.labels is not None else None
        self.state(ref).apply(ref.index, labels, fs.status, fs.reason, fs.auto)
        if labels is not None:
            self._stats.pop(ref, None)

    def _commit(self, name: str, items: Sequence[tuple[FrameRef, np.ndarray | None, int, int, bool]]) -> Step:
        """Apply (ref, labels or None, status, reason, auto) per frame as one undoable step."""
        step = Step(name)
        for ref, labels, status, reason, auto in items:
            before = self._frame_state(ref, labels is not None)
            after = FrameState(Packed.of(labels) if labels is not None else None, int(status), int(reason), auto)
            self._put(ref, after)
            step.changes.append(Change(ref, before, after))
        self.history.push(step)
        return step

    def _restore(self, step: Step | None, which: str) -> Step | None:
        if step is None:
            return None
        self.cancel_stroke()
        changes = step.changes if which == "after" else list(reversed(step.changes))
        for ch in changes:
            self._put(ch.ref, getattr(ch, which))
        self._goto(self._pos[step.changes[0].ref])
        return step

    def undo(self) -> Step | None:
        """Undo the last step (going to its frame); None when there is nothing to undo."""
        return self._restore(self.history.pop_undo(), "before")

    def redo(self) -> Step | None:
        return self._restore(self.history.pop_redo(), "after")

    # -- verdicts -----------------------------------------------------------------------------
    def _verdict(self) -> None:
        self.verdict_times.append(self._clock())

    def accept(self, advance: bool = True) -> Step:
        """Accept the current frame (``edited`` stays ``edited``) and go to the next one."""
        ref = self.current
        status = Status.EDITED if self.status(ref) == Status.EDITED else Status.ACCEPTED
        step = self._commit("accept", [(ref, None, status, 0, False)])
        self._verdict()
        if advance:
            self.next()
        return step

    def reject(self, reason: int = 0, advance: bool = True) -> Step:
        """Reject the current frame with a reason digit (0: none yet) and go to the next one."""
        ref = self.current
        step = self._commit("reject", [(ref, None, Status.REJECTED, reason, False)])
        self.last_rejected = ref
        self._verdict()
        if advance:
            self.next()
        return step

    def set_reason(self, digit: int) -> FrameRef | None:
        """Give the frame just rejected (or the current frame, if rejected) reason ``digit`` 1..9;
        None when neither is rejected."""
        for ref in (self.last_rejected, self.current):
            if ref is not None and self.status(ref) == Status.REJECTED:
                self._commit(f"reason {digit}", [(ref, None, Status.REJECTED, digit, False)])
                return ref
        return None

    def reset_to_auto(self) -> Step:
        """The current frame's labels back to the auto label, status ``unreviewed``."""
        ref = self.current
        return self._commit("reset", [(ref, np.array(self.auto_labels(ref)), Status.UNREVIEWED, 0, True)])

    # -- label edits --------------------------------------------------------------------------
    def edit(self, name: str, new: np.ndarray, ref: FrameRef | None = None) -> Step | None:
        """Replace a frame's labels by ``new`` (status ``edited``); None when nothing changes."""
        ref = ref or self.current
        if np.array_equal(new, self.state(ref).labels(ref.index)):
            return None
        return self._commit(name, [(ref, new, Status.EDITED, 0, False)])

    def begin_stroke(self, x: int, y: int, erase: bool = False) -> None:
        """Start a brush (or eraser) stroke at pixel (x, y) with the active class and radius."""
        self.state()._need_writable()
        self._stroke = _Stroke(np.array(self.state().labels(self.current.index)), (int(x), int(y)), erase)
        self._paint([(int(x), int(y))])

    def _paint(self, pts: list[tuple[int, int]]) -> None:
        """Paint a piece of the stroke into the window around it only (the same pixels as
        painting the whole frame: the stroke lies inside the window), so a mouse move costs
        little whatever the frame size."""
        s, t = self._stroke, self.tool
        h, w = s.labels.shape
        r = t.radius + 1
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        x0, y0 = max(0, min(xs) - r), max(0, min(ys) - r)
        x1, y1 = min(w, max(xs) + r + 1), min(h, max(ys) + r + 1)
        if x0 >= x1 or y0 >= y1:
            return
        win = s.labels[y0:y1, x0:x1]
        local = [(x - x0, y - y0) for x, y in pts]
        if s.erase:
            win[...] = masks.erase_stroke(win, local, t.radius, t.cls)
        else:
            win[...] = masks.brush_stroke(win, local, t.radius, t.cls, t.overwrite)

    def extend_stroke(self, x: int, y: int) -> None:
        """The stroke goes on to (x, y), joined to the last point by a line (no gaps)."""
        if self._stroke is None:
            return
        p = (int(x), int(y))
        self._paint([self._stroke.last, p])
        self._stroke.last = p

    def end_stroke(self) -> Step | None:
        """Finish the stroke: one undoable, durable step (None if it changed nothing)."""
        s, self._stroke = self._stroke, None
        if s is None:
            return None
        return self.edit("eraser" if s.erase else "brush", s.labels)

    def cancel_stroke(self) -> None:
        self._stroke = None

    @property
    def stroking(self) -> bool:
        return self._stroke is not None

    def fill(self, x: int, y: int) -> Step | None:
        """Flood-fill the region under pixel (x, y) with the active class."""
        return self.edit("fill", masks.flood_fill(self.labels(), x, y, self.tool.cls))

    def delete_blob(self, x: int, y: int) -> Step | None:
        return self.edit("delete blob", masks.delete_blob(self.labels(), x, y))

    def keep_largest(self) -> Step | None:
        return self.edit("keep largest", masks.keep_largest_per_class(self.labels()))

    def _hands(self) -> tuple[int, ...]:
        return masks.HANDS if self.tool.cls == masks.BACKGROUND else (self.tool.cls,)

    def grow(self, px: int = 1) -> Step | None:
        """Grow the active hand (both when the class is background) by ``px`` pixels."""
        lab = self.labels()
        for c in self._hands():
            lab = masks.grow_class(lab, c, px)
        return self.edit("grow", lab)

    def shrink(self, px: int = 1) -> Step | None:
        lab = self.labels()
        for c in self._hands():
            lab = masks.shrink_class(lab, c, px)
        return self.edit("shrink", lab)

    def swap_hands(self) -> Step | None:
        return self.edit("swap", masks.swap_left_right(self.labels()))

    def copy_previous(self) -> Step | None:
        """The previous frame's labels (same shard) onto this frame; None on the first frame."""
        prev = self.neighbour(self.current, -1)
        return None if prev is None else self.edit("copy previous", np.array(self.labels(prev)))

    def grabcut(self, rect: tuple[int, int, int, int]) -> Step | None:
        """GrabCut inside ``rect`` (x, y, w, h pixels) on the colour image: the foreground becomes
        the active hand, its other pixels inside the rectangle lose that hand."""
        from glovelabel.colour import grabcut_rect

        rgb = self.colour()
        cls = self.tool.cls if self.tool.cls != masks.BACKGROUND else masks.LEFT
        if rgb is None:
            return None
        x, y, w, h = rect
        fg = grabcut_rect(rgb, rect)
        lab = np.array(self.labels())
        box = np.zeros(lab.shape, bool)
        box[max(0, y):y + h, max(0, x):x + w] = True
        lab[box & (lab == cls) & ~fg] = masks.BACKGROUND
        keep = () if self.tool.overwrite else tuple(c for c in masks.HANDS if c != cls)
        return self.edit("grabcut", masks.paint_mask(lab, fg & box, cls, keep))

    # -- carrying an edit, stable runs ----------------------------------------------------------
    def carry_preview(self, n: int, direction: int = 1, tol_m: float = 0.03) -> CarryPreview:
        """The current frame's edit (auto label -> current labels) carried to the next (direction
        +1) or previous (-1) ``n`` frames of the shard, limited to pixels of similar depth
        (``tol_m`` metres); rejected frames are left out."""
        src = self.current
        before, after = self.auto_labels(src), self.labels(src)
        targets = []
        if np.array_equal(before, after):
            return CarryPreview(src, targets)
        d_src = self.depth(src)
        for k in range(1, n + 1):
            ref = self.neighbour(src, direction * k)
            if ref is None:
                break
            if self.status(ref) == Status.REJECTED:
                continue
            cur = self.labels(ref)
            new = masks.carry_edit(before, after, cur, d_src, self.depth(ref), tol_m)
            changed = int(np.count_nonzero(new != cur))
            if changed:
                targets.append((ref, new, changed))
        return CarryPreview(src, targets)

    def apply_carry(self, preview: CarryPreview) -> Step | None:
        """Apply a :meth:`carry_preview` as one undoable step (the targets become ``edited``)."""
        if not preview.targets:
            return None
        return self._commit(f"carry to {len(preview.targets)} frames",
                            [(ref, new, Status.EDITED, 0, False) for ref, new, _ in preview.targets])

    def stable_run(self, max_len: int = 300) -> list[FrameRef]:
        """The unreviewed frames from the cursor on (same shard) whose masks change smoothly
        from frame to frame (:func:`~glovelabel.review.suspicion.smooth_step`); the cursor's
        frame first. Empty when the current frame is reviewed."""
        ref = self.current
        if self.status(ref) != Status.UNREVIEWED:
            return []
        st = self.shards[ref.shard].shard
        run = [ref]
        while len(run) < max_len:
            nxt = self.neighbour(run[-1], 1)
            if nxt is None or self.status(nxt) != Status.UNREVIEWED:
                break
            if not smooth_step(self.stats(run[-1]), self.stats(nxt), (st.height, st.width)):
                break
            run.append(nxt)
        return run

    def accept_run(self, run: Sequence[FrameRef]) -> Step | None:
        """Accept every frame of ``run`` in one undoable step, then go past it."""
        if not run:
            return None
        step = self._commit(f"accept run of {len(run)}", [(r, None, Status.ACCEPTED, 0, False) for r in run])
        for _ in run:
            self._verdict()
        self._goto(self._pos[run[-1]])
        self.next()
        return step

    # -- re-seeding ---------------------------------------------------------------------------
    def reseed_model(self):
        """A colour model (:class:`glovelabel.colour.ColourModel`) from the current frame's
        colour under its current labels. InputError when a hand has too few pixels."""
        import cv2

        from glovelabel.colour import ColourModel, HSVRange
        from glovelabel.errors import ConfigError

        rgb, lab = self.colour(), self.labels()
        if rgb is None:
            raise InputError(self.state().path, "no colour images: the colour model cannot be re-seeded")
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        try:
            ranges = [HSVRange.from_pixels(hsv[lab == c]) for c in masks.HANDS]
        except ConfigError as e:
            raise InputError(self.state().path, f"frame {self.current.index}: {e}") from None
        prov = {"method": "review-reseed", "shard": self.state().path.name, "frame": self.current.index}
        return ColourModel(ranges[0], ranges[1], prov)

    def relabel_unreviewed(self, model, progress: Progress | None = None) -> Step | None:
        """Label again, with colour ``model``, every unreviewed frame of the current recording
        (all its shards here); reviewed frames are not touched. One undoable step."""
        from glovelabel.label import LabelParams, Labeller

        rec = self.state().shard.meta.recording_id
        todo = [r for r in self.frames if self.shards[r.shard].shard.meta.recording_id == rec
                and self.status(r) == Status.UNREVIEWED]
        items = []
        for k, ref in enumerate(todo):
            st = self.shards[ref.shard]
            if k == 0 or todo[k - 1].shard != ref.shard or todo[k - 1].index != ref.index - 1:
                labeller = Labeller(model, LabelParams.from_dict(st.shard.meta.params.get("label", {})))
            new = labeller.label(st.colour(ref.index), st.depth(ref.index))
            if not np.array_equal(new, st.labels(ref.index)):
                items.append((ref, new, Status.UNREVIEWED, 0, True))
            if progress is not None:
                progress(k + 1, len(todo))
        for s in sorted({r.shard for r in todo}):
            self.shards[s].set_colour_model(model.to_dict())
        return self._commit(f"re-label {len(items)} frames", items) if items else None

    # -- progress, saving ---------------------------------------------------------------------
    def counts(self) -> dict[str, int]:
        """Frames per status name over all shards."""
        total = np.zeros(len(Status), np.int64)
        for st in self.shards:
            total += np.bincount(st.status, minlength=len(Status))[:len(Status)]
        return {s.label: int(total[int(s)]) for s in Status}

    def throughput(self) -> float:
        """Verdicts per minute this session (0 before the second one)."""
        t = self.verdict_times
        if len(t) < 2 or t[-1] <= t[0]:
            return 0.0
        return 60.0 * (len(t) - 1) / (t[-1] - t[0])

    @property
    def pending(self) -> int:
        """Frames whose changes are in journals, not yet merged into the shard files."""
        return sum(st.pending for st in self.shards)

    def merge(self, progress: Progress | None = None) -> int:
        """Merge every shard's journal into its shard file; the number of shards rewritten."""
        self.cancel_stroke()
        done = 0
        for st in self.shards:
            done += st.merge(progress)
        self._stats.clear()
        return done

    def close(self, merge: bool = True, progress: Progress | None = None) -> None:
        """Merge (unless ``merge`` is False) and release every shard."""
        errors = []
        for st in self.shards:
            try:
                st.close(merge=merge, progress=progress)
            except Exception as e:  # release the other shards' locks even if one merge fails
                errors.append(e)
        self.shards_closed = True
        if errors:
            raise errors[0]
