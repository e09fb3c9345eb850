"""The frame view: the current frame drawn with half-block cells (:mod:`.cells`), fitted to the
widget, plus the mouse tools: brush / eraser strokes (every mouse position joined to the last
by a line), fill and blob deletion on a click, GrabCut on a dragged rectangle."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from textual import events
from textual.message import Message
from textual.strip import Strip
from textual.widget import Widget

from glovelabel.review.render import ViewOptions, Viewport, compose, draw_cursor, draw_rect
from glovelabel.review.session import ReviewSession
from glovelabel.review.store import ReadOnlyError
from glovelabel.review.widgets.cells import canvas_strips
from glovelabel.review.widgets.filmstrip import SPAN

_KEEP_DRAWINGS = 4  # drawings kept: the current frame, the one drawn ahead, a step back
AHEAD_DELAY_S = 0.06  # s without a key before the next frame is drawn ahead


@dataclass
class _Drawn:
    """Frame drawn at one size and view: the canvas (RGB pixels), its viewport, its cells."""

    key: tuple
    inputs: tuple
    canvas: np.ndarray
    vp: Viewport
    strips: list[Strip]


class FrameView(Widget):
    """Draws ``session``'s current frame with ``options``; posts :class:`FrameView.Edited`
    after a mouse edit and :class:`FrameView.Refused` when the shard is read-only."""

    DEFAULT_CSS = "FrameView { width: 1fr; height: 1fr; }"

    class Edited(Message):
        """A mouse edit was committed (``name``: the step's name; None: nothing changed)."""

        def __init__(self, name: str | None) -> None:
            super().__init__()
            self.name = name

    class Refused(Message):
        def __init__(self, text: str) -> None:
            super().__init__()
            self.text = text

    def __init__(self, session: ReviewSession, options: ViewOptions, **kw):
        super().__init__(**kw)
        self.session = session
        self.options = options
        self._strips: list[Strip] = []
        self._vp: Viewport | None = None
        self._mouse: tuple[int, int] | None = None  # image pixel under the mouse
        self._drag_start: tuple[int, int] | None = None  # GrabCut rectangle corner
        self.last_draw_s = 0.0  #: seconds the last redraw took (compose + cells)
        self.last_move_s = 0.0  #: seconds the last mouse-move handling took
        self._redraw_pending = False
        self._drawn: dict = {}  # FrameRef -> _Drawn, oldest first
        self._ahead_timer = None

    # -- drawing ------------------------------------------------------------------------------
    def _key(self, ref) -> tuple:
        o = self.options
        return (ref, o.view, o.opacity, o.outline, o.zoom, o.centre, self.size.width, self.size.height)

    def _inputs(self, ref) -> tuple:
        """The arrays a drawing of ``ref`` is made from: a drawing is reused only while they are
        the very same objects (an edit or a merge makes new ones; a stroke is never cached)."""
        s = self.session
        auto = s.auto_labels(ref) if self.options.view == "compare" else None
        return s.labels(ref), s.colour(ref), auto

    def _draw(self, ref) -> _Drawn:
        """Compose frame ``ref`` at the widget's size and turn it into cells."""
        s, w, h = self.session, self.size.width, self.size.height
        labels, rgb, auto = inputs = self._inputs(ref)
        canvas, vp = compose(rgb, lambda: s.depth(ref), labels, self.options, w, 2 * h, auto,
                             s.state(ref).shard.meta.depth_range_m)
        return _Drawn(self._key(ref), inputs, canvas, vp, canvas_strips(canvas))

    def _drawing(self, ref) -> _Drawn:
        got = self._drawn.get(ref)
        if (got is not None and not self.session.stroking and got.key == self._key(ref)
                and all(a is b for a, b in zip(got.inputs, self._inputs(ref), strict=True))):
            return got
        got = self._draw(ref)
        if not self.session.stroking:
            self._keep(ref, got)
        return got

    def _keep(self, ref, drawn: _Drawn) -> None:
        self._drawn[ref] = drawn
        while len(self._drawn) > _KEEP_DRAWINGS:
            self._drawn.pop(next(iter(self._drawn)))

    def redraw(self) -> None:
        """Draw the current frame at the widget's size (reusing the drawing made ahead of the
        key when it still matches), the cursor on top, and schedule a repaint."""
        t0 = time.perf_counter()
        if self.size.width <= 0 or self.size.height <= 0:
            return
        d = self._drawing(self.session.current)
        self._vp = d.vp
        self._strips = self._with_overlay(d)
        self.last_draw_s = time.perf_counter() - t0
        self.refresh()
        # the next frame is drawn ahead once no key has come for AHEAD_DELAY_S: a thread started
        # at once would hold the GIL while this frame is rendered to the terminal, and a held
        # key (repeating every ~30 ms) would start one per frame that only competes with it
        if self._ahead_timer is not None:
            self._ahead_timer.stop()
        self._ahead_timer = self.set_timer(AHEAD_DELAY_S, self._prefetch)

    def _with_overlay(self, d: _Drawn) -> list[Strip]:
        # the cursor touches a few rows: only those are turned into cells again
        canvas = d.canvas.copy()
        self._overlay(canvas)
        rows = np.flatnonzero((canvas != d.canvas).any(axis=(1, 2)))
        strips = list(d.strips)
        for r in np.unique(rows // 2).tolist():
            if r < len(strips):
                strips[r] = canvas_strips(canvas[2 * r:2 * r + 2])[0]
        return strips

    def _prefetch(self) -> None:
        # the next frame is read and drawn on a thread while the reviewer looks at this one (the
        # JPEG decoder and zlib release the GIL; the rest runs while the app waits for a key):
        # the next key finds its drawing ready (docs/review.md has the measurement)
        nxt = self.session.neighbour(self.session.current, 1)
        if nxt is not None and not self.session.stroking and nxt not in self._drawn:
            self.run_worker(lambda: self._draw_ahead(nxt), thread=True, group="prefetch", exclusive=True)

    def _draw_ahead(self, ref) -> None:
        s = self.session

        def wanted() -> bool:  # a held key moves on faster than this: then stop, do not compete
            return not s.stroking and s.neighbour(s.current, 1) == ref

        s.prefetch(ref)
        # what the next key needs besides this drawing: the statistics of the frame after it
        # (the status bar's suspicion compares neighbours) and the filmstrip's new thumbnail
        for far in (s.neighbour(ref, 1), s.neighbour(ref, SPAN)):
            if far is not None and wanted():
                s.prefetch(far)
        if wanted() and self.size.width > 0 and self.size.height > 0:
            self._keep(ref, self._draw(ref))

    def _overlay(self, canvas: np.ndarray) -> None:
        tool = self.session.tool
        if self._mouse is None or self._vp is None:
            return
        if tool.tool in ("brush", "eraser"):
            draw_cursor(canvas, self._vp, *self._mouse, tool.radius, tool.cls)
        elif tool.tool == "grabcut" and self._drag_start is not None:
            draw_rect(canvas, self._vp, self._rect())
        else:
            draw_cursor(canvas, self._vp, *self._mouse, 0, tool.cls)

    def on_resize(self, event: events.Resize) -> None:
        self.redraw()

    def render_line(self, y: int) -> Strip:
        if y < len(self._strips):
            return self._strips[y]
        return Strip.blank(self.size.width)

    # -- mouse --------------------------------------------------------------------------------
    def _pixel(self, event: events.MouseEvent) -> tuple[int, int] | None:
        if self._vp is None:
            return None
        # a cell is two pixels high: its centre row is 2y + 0.5
        return self._vp.to_image(event.x, 2 * event.y + 0.5)

    def on_mouse_down(self, event: events.MouseDown) -> None:
        p = self._pixel(event)
        if p is None or event.button != 1:
            return
        s = self.session
        try:
            if s.tool.tool in ("brush", "eraser"):
                s.begin_stroke(*p, erase=s.tool.tool == "eraser")
                self.capture_mouse()
            elif s.tool.tool == "grabcut":
                s.state()._need_writable()
                self._drag_start = p
                self.capture_mouse()
            elif s.tool.tool == "fill":
                self._posted(s.fill(*p), "fill")
            elif s.tool.tool == "blob":
                self._posted(s.delete_blob(*p), "delete blob")
        except ReadOnlyError as e:
            self.post_message(self.Refused(str(e)))
        self._mouse = p
        self.redraw()

    def on_mouse_move(self, event: events.MouseMove) -> None:
        t0 = time.perf_counter()
        p = self._pixel(event)
        if p is not None:
            self._mouse = p
            if self.session.stroking:
                self.session.extend_stroke(*p)
        self.last_move_s = time.perf_counter() - t0
        self._redraw_soon()

    def _redraw_soon(self) -> None:
        # a fast drag sends many moves: each extends the stroke at once (cheap), the picture is
        # drawn once after the queued events are handled, not once per event
        if not self._redraw_pending:
            self._redraw_pending = True
            self.call_after_refresh(self._pending_redraw)

    def _pending_redraw(self) -> None:
        self._redraw_pending = False
        self.redraw()

    def on_mouse_up(self, event: events.MouseUp) -> None:
        p = self._pixel(event)
        s = self.session
        if s.stroking:
            if p is not None:
                s.extend_stroke(*p)
            self.release_mouse()
            step = s.end_stroke()
            self.post_message(self.Edited(step.name if step else None))
        elif self._drag_start is not None:
            if p is not None:
                self._mouse = p
            rect = self._rect()
            self._drag_start = None
            self.release_mouse()
            if rect[2] >= 4 and rect[3] >= 4:
                self._posted(s.grabcut(rect), "grabcut")
        self.redraw()

    def _rect(self) -> tuple[int, int, int, int]:
        (x0, y0), (x1, y1) = self._drag_start, self._mouse or self._drag_start
        return min(x0, x1), min(y0, y1), abs(x1 - x0), abs(y1 - y0)

    def _posted(self, step, name: str) -> None:
        self.post_message(self.Edited(step.name if step else None))

    def on_leave(self, event: events.Leave) -> None:
        if not self.session.stroking:
            self._mouse = None
            self.redraw()
