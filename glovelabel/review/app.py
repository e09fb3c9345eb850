"""The one app factory: :func:`make_app` builds the reviewer from a session, for the CLI
(``glovelabel review``), the tests (``App.run_test``) and the benchmarks alike."""

from __future__ import annotations

from textual.app import App
from textual.filter import ANSIToTruecolor

from glovelabel.review.screens.main import MainScreen
from glovelabel.review.session import ReviewSession


class ReviewApp(App):
    """The reviewer: one :class:`MainScreen` over ``session``; ``keymap`` rebinds keys by id
    (:data:`glovelabel.review.keys.KEYS`)."""

    TITLE = "glovelabel review"
    ENABLE_COMMAND_PALETTE = False

    def __init__(self, session: ReviewSession, keymap: dict[str, str] | None = None):
        super().__init__()
        self.session = session
        self.keymap = dict(keymap or {})

    def get_line_filters(self):
        """Textual's filters without the ANSI-to-truecolor one: every cell of the frame view is
        truecolor already, and that filter (an LRU of 1024 styles) misses on nearly every
        cell of a photo, costing more than the drawing itself (docs/review.md). The few
        named colours of the status bar then show in the terminal's own palette."""
        return [f for f in super().get_line_filters() if not isinstance(f, ANSIToTruecolor)]

    def on_mount(self) -> None:
        if self.keymap:
            self.set_keymap(self.keymap)
        self.push_screen(MainScreen(self.session, self.keymap))

    @property
    def main(self) -> MainScreen:
        return next(s for s in self.screen_stack if isinstance(s, MainScreen))


def make_app(session: ReviewSession, keymap: dict[str, str] | None = None) -> ReviewApp:
    return ReviewApp(session, keymap)
