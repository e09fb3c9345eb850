"""The one app factory: :func:`make_app` builds the reviewer from a session, for the CLI
(``glovelabel review``), the tests (``App.run_test``) and the benchmarks alike."""

from __future__ import annotations

from textual.app import App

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

    def on_mount(self) -> None:
        if self.keymap:
            self.set_keymap(self.keymap)
        self.push_screen(MainScreen(self.session, self.keymap))

    @property
    def main(self) -> MainScreen:
        return next(s for s in self.screen_stack if isinstance(s, MainScreen))


def make_app(session: ReviewSession, keymap: dict[str, str] | None = None) -> ReviewApp:
    return ReviewApp(session, keymap)
