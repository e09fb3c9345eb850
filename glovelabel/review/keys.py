"""The reviewer's keys: one table of (id, default keys, action, description), and the config
file that rebinds them. No Textual: the app turns the table into ``Binding`` objects and the
config into a keymap (``App.set_keymap``), the help screen lists the same table.

Config file (TOML), ``--keys FILE`` or ``$XDG_CONFIG_HOME/glovelabel/review.toml``::

    [keys]
    accept = "enter,a"     # an id from the table, then Textual key names, comma-separated
    reject = "delete"

    [reasons]
    1 = "glove not detected"
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

from glovelabel.errors import InputError


class Key(NamedTuple):
    id: str
    keys: str
    action: str
    description: str
    show: bool = False  #: shown in the footer


KEYS: tuple[Key, ...] = (
    # deciding and moving
    Key("accept", "a", "accept", "accept, next frame", True),
    Key("reject", "x", "reject", "reject, next frame (then 1-9: reason)", True),
    Key("next", "n,right", "next", "next frame", True),
    Key("prev", "p,left", "prev", "previous frame", True),
    Key("next_unreviewed", "u", "next_unreviewed", "next unreviewed frame", True),
    Key("jump", "g", "jump", "jump to frame number"),
    Key("filter", "f", "cycle_filter", "filter by status: all / unreviewed / accepted / rejected / edited"),
    Key("queue", "w", "toggle_queue", "order: frame order <-> worst first (suspicion queue)", True),
    Key("run", "t", "accept_run", "accept the stable run from here (preview first)"),
    Key("reset", "R", "reset", "reset this frame to the auto label"),
    # correcting
    Key("undo", "z", "undo", "undo (any frame; goes there)", True),
    Key("redo", "y", "redo", "redo"),
    Key("swap", "s", "swap", "swap left and right hands in this frame"),
    Key("brush", "b", "tool('brush')", "tool: brush (drag)"),
    Key("eraser", "e", "tool('eraser')", "tool: eraser of the active class (drag)"),
    Key("fill", "F", "tool('fill')", "tool: flood fill (click)"),
    Key("blob", "d", "tool('blob')", "tool: delete the blob under the click"),
    Key("grabcut", "G", "tool('grabcut')", "tool: GrabCut in a dragged rectangle"),
    Key("class_left", "l", "set_class(1)", "active class: left"),
    Key("class_right", "r", "set_class(2)", "active class: right"),
    Key("class_bg", "k", "set_class(0)", "active class: background"),
    Key("bigger", "right_square_bracket", "brush_size(1)", "brush bigger"),
    Key("smaller", "left_square_bracket", "brush_size(-1)", "brush smaller"),
    Key("overwrite", "O", "toggle_overwrite", "brush may overwrite the other hand (off by default)"),
    Key("keep_largest", "K", "keep_largest", "keep the largest blob of each hand"),
    Key("grow", "right_curly_bracket", "grow", "grow the active hand by 1 px (both for background)"),
    Key("shrink", "left_curly_bracket", "shrink", "shrink the active hand by 1 px"),
    Key("copy_prev", "P", "copy_previous", "copy the previous frame's labels"),
    Key("carry", "c", "carry", "carry this frame's edit to the next / previous N frames (preview)"),
    Key("reseed", "S", "reseed", "re-seed the colour model here, re-label unreviewed frames (preview)"),
    # seeing
    Key("view", "v", "cycle_view", "view: colour / depth / labels only / auto | edit"),
    Key("outline", "o", "toggle_outline", "outline only"),
    Key("fullres", "i", "fullres", "full-resolution picture (terminals with Kitty graphics or Sixel)"),
    Key("more_opaque", "full_stop", "opacity(0.15)", "labels more opaque"),
    Key("less_opaque", "comma", "opacity(-0.15)", "labels more transparent"),
    Key("zoom_in", "plus,equals_sign", "zoom(1)", "zoom in (x1 .. x8)"),
    Key("zoom_out", "minus", "zoom(-1)", "zoom out"),
    Key("pan_left", "H", "pan(-1,0)", "pan left"),
    Key("pan_right", "L", "pan(1,0)", "pan right"),
    Key("pan_up", "up", "pan(0,-1)", "pan up"),
    Key("pan_down", "down", "pan(0,1)", "pan down"),
    # session
    Key("save", "ctrl+s", "save", "merge the journal into the shard files now"),
    Key("help", "question_mark", "help", "this help", True),
    Key("quit", "q", "quit_review", "save and quit", True),
)
REASON_KEYS = tuple(str(d) for d in range(1, 10))  #: digits: reason of the frame just rejected


def default_config_path() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "glovelabel" / "review.toml"


def load_config(path: str | os.PathLike | None) -> tuple[dict[str, str], dict[int, str]]:
    """(keymap {id: keys}, reasons {digit: text}) from a TOML config; ({}, {}) when ``path`` is
    None and the default file does not exist. InputError naming the file on a bad file, an
    unknown id or a reason key that is not a digit 1..9."""
    explicit = path is not None
    p = Path(path) if explicit else default_config_path()
    if not p.exists():
        if explicit:
            raise InputError(p, "no such key config file")
        return {}, {}
    import tomllib

    try:
        doc = tomllib.loads(p.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise InputError(p, f"cannot read the key config ({e})") from None
    ids = {k.id for k in KEYS}
    keys = doc.get("keys", {})
    bad = sorted(set(keys) - ids)
    if bad:
        raise InputError(p, f"unknown key id(s) {', '.join(bad)} (known: {', '.join(sorted(ids))})")
    reasons = {}
    for k, v in doc.get("reasons", {}).items():
        if not (str(k).isdigit() and 1 <= int(k) <= 9):
            raise InputError(p, f"reason {k!r}: reasons are numbered 1..9")
        reasons[int(k)] = str(v)
    return {k: str(v) for k, v in keys.items()}, reasons
