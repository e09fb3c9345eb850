"""The filmstrip: small pictures of the neighbouring frames with their status, the current
one marked; thumbnails are cached per frame and redrawn only when that frame's labels change."""

from __future__ import annotations

from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip
from textual.widget import Widget

from glovelabel.review.history import FrameRef
from glovelabel.review.render import thumbnail
from glovelabel.review.session import ReviewSession
from glovelabel.review.widgets.cells import canvas_strips
from glovelabel.review.widgets.status_bar import STATUS_STYLE

THUMB_W, THUMB_H = 16, 4  # cells; 16 x 8 pixels
SPAN = 3  # frames each side


class Filmstrip(Widget):
    DEFAULT_CSS = "Filmstrip { height: 5; }"

    def __init__(self, session: ReviewSession, **kw):
        super().__init__(**kw)
        self.session = session
        self._thumbs: dict[FrameRef, tuple[int, list[Strip]]] = {}
        self._lines: list[Strip] = []

    def _thumb(self, ref: FrameRef) -> list[Strip]:
        s = self.session
        lab = s.state(ref).labels(ref.index)
        key = hash(lab.tobytes()[::97])  # cheap change check: a sample of the label bytes
        got = self._thumbs.get(ref)
        if got is None or got[0] != key:
            # depth is read only for a shard without colour
            canvas = thumbnail(s.colour(ref), lambda: s.depth(ref), lab, THUMB_W, 2 * THUMB_H)
            got = self._thumbs[ref] = (key, canvas_strips(canvas))
            if len(self._thumbs) > 64:
                self._thumbs.pop(next(iter(self._thumbs)))
        return got[1]

    def redraw(self) -> None:
        s, cur = self.session, self.session.current
        refs = [s.neighbour(cur, d) for d in range(-SPAN, SPAN + 1)]
        rows: list[list[Segment]] = [[] for _ in range(THUMB_H + 1)]
        gap = Segment(" ")
        for ref in refs:
            if ref is None:
                for r in rows:
                    r.append(Segment(" " * (THUMB_W + 1)))
                continue
            strips = self._thumb(ref)
            for y in range(THUMB_H):
                rows[y].extend(strips[y]._segments if y < len(strips) else [Segment(" " * THUMB_W)])
                rows[y].append(gap)
            st = s.status(ref)
            mark = ">" if ref == cur else " "
            label = f"{mark}{ref.index} {st.label[:3]}"[:THUMB_W].ljust(THUMB_W + 1)
            rows[THUMB_H].append(Segment(label, Style.parse(("bold " if ref == cur else "") + STATUS_STYLE[st])))
        self._lines = [Strip(r) for r in rows]
        self.refresh()

    def render_line(self, y: int) -> Strip:
        return self._lines[y] if y < len(self._lines) else Strip.blank(self.size.width)

