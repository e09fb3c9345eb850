"""The main screen: banner (read-only), frame view, filmstrip, status bar, footer; every key's
action. The actions only call the session (:mod:`glovelabel.review.session`) and redraw."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.screen import Screen
from textual.widgets import Footer, Static

from glovelabel.errors import GloveLabelError
from glovelabel.review.keys import KEYS, REASON_KEYS
from glovelabel.review.render import VIEWS, ZOOMS, ViewOptions, compose
from glovelabel.review.screens.dialogs import ConfirmScreen, HelpScreen, JumpScreen, ProgressScreen
from glovelabel.review.session import ReviewSession
from glovelabel.review.store import ReadOnlyError
from glovelabel.review.widgets.filmstrip import Filmstrip
from glovelabel.review.widgets.frame_view import FrameView
from glovelabel.review.widgets.status_bar import StatusBar
from glovelabel.shards import Status

FILTERS = (None, (Status.UNREVIEWED,), (Status.ACCEPTED,), (Status.REJECTED,), (Status.EDITED,))
CARRY_DEFAULT_N = 5


class Picture(Static):
    """A still picture (a canvas of cells) inside a dialog."""

    def __init__(self, strips):
        super().__init__()
        self._strips = strips
        self.styles.height = len(strips)

    def render_line(self, y: int):
        from textual.strip import Strip

        return self._strips[y] if y < len(self._strips) else Strip.blank(self.size.width)


class MainScreen(Screen):
    BINDINGS = [Binding(k.keys, k.action, k.description, show=k.show, id=k.id) for k in KEYS] + \
               [Binding(d, f"reason({d})", f"reason {d}", show=False) for d in REASON_KEYS]
    DEFAULT_CSS = """
    #banner { background: $error; color: $text; height: 1; padding: 0 1; display: none; }
    #banner.shown { display: block; }
    """

    def __init__(self, session: ReviewSession, keymap: dict[str, str] | None = None):
        super().__init__()
        self.session = session
        self.options = ViewOptions()
        self.keymap = keymap or {}
        self.note = ""
        self._filter = 0

    def compose(self) -> ComposeResult:
        yield Static("", id="banner")
        yield FrameView(self.session, self.options, id="frame")
        yield Filmstrip(self.session, id="filmstrip")
        yield StatusBar(id="status")
        yield Footer()

    def on_mount(self) -> None:
        ro = [st for st in self.session.shards if st.read_only]
        if ro:
            banner = self.query_one("#banner", Static)
            banner.update(f"READ-ONLY: {ro[0].path.name}: {ro[0].read_only_reason}; verdicts and edits are off")
            banner.add_class("shown")
        self.refresh_all()

    # -- drawing ------------------------------------------------------------------------------
    def refresh_all(self, note: str | None = None) -> None:
        if note is not None:
            self.note = note
        self.query_one(FrameView).redraw()
        self.query_one(Filmstrip).redraw()
        self.query_one(StatusBar).show(self.session, self.options, self.note)

    def _do(self, fn, *args, done: str = "") -> object:
        """Run a session call; a read-only shard or a user error becomes a note, not a crash."""
        try:
            out = fn(*args)
        except ReadOnlyError as e:
            self.refresh_all(f"read-only: {e.message}")
            return None
        except GloveLabelError as e:
            self.refresh_all(str(e))
            return None
        self.refresh_all(done if out is not None or not done else "nothing changed")
        return out

    def on_frame_view_edited(self, message: FrameView.Edited) -> None:
        self.refresh_all(message.name or "nothing changed")

    def on_frame_view_refused(self, message: FrameView.Refused) -> None:
        self.refresh_all(message.text)

    # -- deciding and moving ------------------------------------------------------------------
    def action_accept(self) -> None:
        self._do(self.session.accept, done="accepted")

    def action_reject(self) -> None:
        self._do(self.session.reject, done="rejected: press 1-9 for a reason")

    def action_reason(self, digit: int) -> None:
        ref = self._do(self.session.set_reason, digit)
        text = self.session.state().reasons.get(digit, "?")
        self.refresh_all(f"reason {digit} ({text}) for frame #{ref.index}" if ref else "reject a frame first (x)")

    def action_next(self) -> None:
        self.refresh_all("" if self.session.next() else "last frame")

    def action_prev(self) -> None:
        self.refresh_all("" if self.session.prev() else "first frame")

    def action_next_unreviewed(self) -> None:
        self.refresh_all("" if self.session.next_unreviewed() else "no unreviewed frame left")

    def action_jump(self) -> None:
        def go(n: int | None) -> None:
            if n is not None:
                self.session.jump(n)
            self.refresh_all("")

        self.app.push_screen(JumpScreen(len(self.session.frames)), go)

    def action_cycle_filter(self) -> None:
        self._filter = (self._filter + 1) % len(FILTERS)
        self.session.set_filter(FILTERS[self._filter])
        self.refresh_all("")

    def action_toggle_queue(self) -> None:
        if self.session.order == "suspicion":
            self.session.set_order("frame")
            self.refresh_all("frame order")
            return
        self.run_long("scoring every frame (suspicion queue)", lambda p: self.session.set_order("suspicion", p),
                      "worst first: most suspicious frame")

    def action_accept_run(self) -> None:
        run = self.session.stable_run()
        if len(run) < 2:
            self.refresh_all("no stable run of unreviewed frames starts here")
            return
        text = (f"accept the stable run: {len(run)} unreviewed frames, #{run[0].index} .. #{run[-1].index} of "
                f"{self.session.state().path.name} (masks change smoothly from frame to frame)")

        def done(yes: bool) -> None:
            self._do(self.session.accept_run, run, done=f"accepted {len(run)} frames") if yes else \
                self.refresh_all("cancelled")

        self.app.push_screen(ConfirmScreen(text), done)

    def action_reset(self) -> None:
        self._do(self.session.reset_to_auto, done="reset to the auto label")

    # -- correcting ---------------------------------------------------------------------------
    def action_undo(self) -> None:
        step = self._do(self.session.undo)
        self.refresh_all(f"undid {step.name}" if step else "nothing to undo")

    def action_redo(self) -> None:
        step = self._do(self.session.redo)
        self.refresh_all(f"redid {step.name}" if step else "nothing to redo")

    def action_swap(self) -> None:
        self._do(self.session.swap_hands, done="swapped left and right")

    def action_keep_largest(self) -> None:
        self._do(self.session.keep_largest, done="kept the largest blob per hand")

    def action_grow(self) -> None:
        self._do(self.session.grow, done="grown by 1 px")

    def action_shrink(self) -> None:
        self._do(self.session.shrink, done="shrunk by 1 px")

    def action_copy_previous(self) -> None:
        self._do(self.session.copy_previous, done="copied the previous frame's labels")

    def action_tool(self, name: str) -> None:
        self.session.tool.tool = name
        self.refresh_all(f"tool: {name}")

    def action_set_class(self, cls: int) -> None:
        self.session.tool.cls = cls
        self.refresh_all("")

    def action_brush_size(self, delta: int) -> None:
        t = self.session.tool
        t.radius = max(0, min(60, t.radius + delta * max(1, t.radius // 4)))
        self.refresh_all("")

    def action_toggle_overwrite(self) -> None:
        self.session.tool.overwrite = not self.session.tool.overwrite
        self.refresh_all("brush overwrites the other hand" if self.session.tool.overwrite else
                         "brush keeps the other hand")

    def action_carry(self, n: int = CARRY_DEFAULT_N, direction: int = 1) -> None:
        s = self.session
        preview = s.carry_preview(n, direction)
        if not preview.targets:
            self.refresh_all("no edit on this frame to carry (or nothing would change)")
            return
        lines = [f"carry this frame's edit to the {'next' if direction > 0 else 'previous'} {n} frames "
                 f"(pixels of similar depth only):"]
        lines += [f"  #{ref.index}: {px} px change" for ref, _, px in preview.targets]
        ref, new, _ = preview.targets[0]
        canvas, _ = compose(s.colour(ref), s.depth(ref), new, self.options, 60, 24)
        from glovelabel.review.widgets.cells import canvas_strips

        def done(yes: bool) -> None:
            self._do(s.apply_carry, preview, done=f"carried to {len(preview.targets)} frames") if yes else \
                self.refresh_all("cancelled")

        lines.append(f"preview of #{ref.index} after the carry:")
        self.app.push_screen(ConfirmScreen("\n".join(lines), Picture(canvas_strips(canvas))), done)

    def action_reseed(self) -> None:
        s = self.session
        try:
            model = s.reseed_model()
        except GloveLabelError as e:
            self.refresh_all(str(e))
            return
        n = sum(1 for r in s.frames if s.status(r) == Status.UNREVIEWED)
        text = (f"re-seed the colour model from frame #{s.current.index}: left {model.left.to_dict()}, "
                f"right {model.right.to_dict()}; then re-label the {n} unreviewed frames of recording "
                f"{s.state().shard.meta.recording_id} (reviewed frames are not touched; undo reverts it)")

        def done(yes: bool) -> None:
            if yes:
                self.run_long("re-labelling unreviewed frames", lambda p: s.relabel_unreviewed(model, p),
                              "re-labelled the unreviewed frames")
            else:
                self.refresh_all("cancelled")

        self.app.push_screen(ConfirmScreen(text), done)

    # -- seeing -------------------------------------------------------------------------------
    def action_cycle_view(self) -> None:
        self.options.view = VIEWS[(VIEWS.index(self.options.view) + 1) % len(VIEWS)]
        self.refresh_all("")

    def action_toggle_outline(self) -> None:
        self.options.outline = not self.options.outline
        self.refresh_all("")

    def action_opacity(self, delta: float) -> None:
        self.options.opacity = min(1.0, max(0.0, self.options.opacity + delta))
        self.refresh_all("")

    def action_zoom(self, step: int) -> None:
        k = ZOOMS.index(self.options.zoom) if self.options.zoom in ZOOMS else 0
        self.options.zoom = ZOOMS[min(len(ZOOMS) - 1, max(0, k + step))]
        if self.options.zoom == 1:
            self.options.centre = None
        self.refresh_all("")

    def action_pan(self, dx: int, dy: int) -> None:
        st = self.session.state().shard
        cx, cy = self.options.centre or (st.width / 2, st.height / 2)
        step = max(st.width, st.height) / (4 * self.options.zoom)
        self.options.centre = (min(max(cx + dx * step, 0), st.width), min(max(cy + dy * step, 0), st.height))
        self.refresh_all("")

    def action_fullres(self) -> None:
        from glovelabel.review.widgets import fullres

        if fullres.protocol() is None:
            self.refresh_all("no graphics protocol (Kitty / Sixel) in this terminal: the half-block view is it")
            return
        s = self.session
        rgb = s.colour() if s.colour() is not None else None
        if rgb is None:
            self.refresh_all("this shard has no colour images")
            return
        from glovelabel.review.render import tint

        picture = fullres.image_widget(tint(rgb, s.labels(), self.options.opacity, self.options.outline))
        picture.styles.height = max(10, self.size.height - 8)
        self.app.push_screen(ConfirmScreen(f"frame #{s.current.index}, full resolution ({fullres.protocol()})",
                                           picture))

    # -- session ------------------------------------------------------------------------------
    def action_save(self) -> None:
        # synchronous: an edit made while the journal is being merged could be lost with it
        n = self._do(self.session.merge)
        self.refresh_all(f"merged into {n} shard file(s)" if n else "nothing to merge")

    def action_help(self) -> None:
        self.app.push_screen(HelpScreen(self.keymap))

    def action_quit_review(self) -> None:
        self.session.cancel_stroke()
        self.app.exit(0)

    def run_long(self, title: str, work, done: str) -> None:
        """``work(progress)`` on a worker thread behind a progress screen (which blocks input)."""
        screen = ProgressScreen(title)
        self.app.push_screen(screen)

        def progress(k: int, n: int) -> None:
            if k == n or k % 16 == 0:
                self.app.call_from_thread(screen.advance, k, n)

        def run() -> None:
            try:
                work(progress)
                note = done
            except GloveLabelError as e:
                note = str(e)
            self.app.call_from_thread(self._finish_long, note)

        self.run_worker(run, thread=True, exclusive=True, group="long")

    def _finish_long(self, note: str) -> None:
        self.app.pop_screen()
        self.refresh_all(note)
