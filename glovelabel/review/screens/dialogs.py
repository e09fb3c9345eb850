"""Modal dialogs: the help screen (every key), a preview to confirm, a frame number prompt
and a progress screen for long work (re-labelling, the suspicion queue)."""

from __future__ import annotations

from rich.table import Table
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical, VerticalScroll
from textual.keys import key_to_character
from textual.screen import ModalScreen
from textual.widgets import Input, ProgressBar, Static

from glovelabel.review.keys import KEYS

DIALOG_CSS = """
{name} {{ align: center middle; }}
{name} > Vertical {{ width: 90%; max-width: 120; height: auto; max-height: 90%; border: thick $accent;
                     background: $surface; padding: 1 2; }}
"""


class HelpScreen(ModalScreen[None]):
    """Every key of the reviewer (the current bindings, so a rebinding shows here)."""

    DEFAULT_CSS = DIALOG_CSS.format(name="HelpScreen") + "HelpScreen VerticalScroll { height: auto; max-height: 40; }"
    BINDINGS = [Binding("escape,question_mark,q", "dismiss", "close")]

    def __init__(self, keymap: dict[str, str]):
        super().__init__()
        self.keymap = keymap

    def compose(self) -> ComposeResult:
        t = Table(title="glovelabel review: keys", expand=True, box=None)
        t.add_column("key", style="bold cyan", no_wrap=True)
        t.add_column("does")
        for k in KEYS:
            keys = [key_to_character(x.strip()) or x.strip() for x in self.keymap.get(k.id, k.keys).split(",")]
            t.add_row(" / ".join(keys), k.description)
        t.add_row("1-9", "reason of the frame just rejected")
        t.add_row("mouse", "left button: use the tool (drag for brush / eraser / GrabCut)")
        with Vertical():
            with VerticalScroll():
                yield Static(t)
            yield Static("keys are rebindable: [keys] in ~/.config/glovelabel/review.toml (docs/review.md)",
                         classes="hint")


class ConfirmScreen(ModalScreen[bool]):
    """A preview (text, optionally a picture widget) that ``enter`` confirms and ``escape`` cancels."""

    DEFAULT_CSS = DIALOG_CSS.format(name="ConfirmScreen")
    BINDINGS = [Binding("enter,y", "answer(True)", "apply"), Binding("escape,n", "answer(False)", "cancel")]

    def __init__(self, text, picture=None):
        super().__init__()
        self.text, self.picture = text, picture

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static(self.text, id="preview-text")
            if self.picture is not None:
                yield self.picture
            yield Static("enter: apply   escape: cancel", classes="hint")

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)


class JumpScreen(ModalScreen[int | None]):
    """Asks for a frame number (1-based over all shards)."""

    DEFAULT_CSS = DIALOG_CSS.format(name="JumpScreen")
    BINDINGS = [Binding("escape", "cancel", "cancel")]

    def __init__(self, n_frames: int):
        super().__init__()
        self.n_frames = n_frames

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static(f"jump to frame (1..{self.n_frames}):")
            yield Input(type="integer", id="jump-input")

    def on_input_submitted(self, event: Input.Submitted) -> None:
        try:
            n = int(event.value)
        except ValueError:
            n = 0
        self.dismiss(n if 1 <= n <= self.n_frames else None)

    def action_cancel(self) -> None:
        self.dismiss(None)


class ProgressScreen(ModalScreen[None]):
    """Shown while long work runs on a worker thread; ``advance(done, total)`` from that thread
    through ``App.call_from_thread``."""

    DEFAULT_CSS = DIALOG_CSS.format(name="ProgressScreen")

    def __init__(self, title: str):
        super().__init__()
        self.title_text = title

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static(self.title_text)
            yield ProgressBar(id="work-progress", show_eta=True)

    def advance(self, done: int, total: int) -> None:
        self.query_one(ProgressBar).update(total=total, progress=done)
