"""``glovelabel review``: the mask-review and correction TUI (docs/review.md).

Textual, h5py and numpy are imported inside the command so ``--help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from glovelabel.cliutil import command, err_console


def review(
    shards: List[Path] = typer.Argument(..., help="Shard files (*.h5), directories of shards, or manifest.json files.",
                                        show_default=False),
    read_only: bool = typer.Option(False, "--read-only", help="Look only: no verdicts or edits, no lock, nothing written."),
    keys: Optional[Path] = typer.Option(None, "--keys", help="Key config: a TOML file whose keys table maps key ids to keys and whose reasons table names the reason digits (docs/review.md); default ~/.config/glovelabel/review.toml when it exists.",
                                        show_default=False),
    merge: bool = typer.Option(True, "--merge/--no-merge", help="On quit, merge the journal into the shard files (--no-merge keeps it in <shard>.review.jsonl for the next session)."),
) -> None:
    """Review and correct the auto labels of shards: accept, reject (with a reason) or edit each frame.

    Every verdict and every finished stroke is written to a journal beside the shard (fsync'd) before the next key is read, so a crash or kill -9 loses at most the stroke being drawn; the journal is replayed on the next open and merged into the shard on quit (a new file renamed over the old one). One reviewer per shard: a second one is refused with the holder's name. Press ? for every key.
    """
    from glovelabel.review.app import make_app
    from glovelabel.review.keys import load_config
    from glovelabel.review.session import ReviewSession
    from glovelabel.review.widgets import fullres
    from glovelabel.shards import find_shards

    paths = find_shards(shards)
    keymap, reasons = load_config(keys)
    session = ReviewSession(paths, read_only=read_only, reasons=reasons or None)
    _report_open(session)
    fullres.probe()  # before Textual takes the terminal: what graphics protocol it speaks
    try:
        make_app(session, keymap).run()
    finally:
        _close(session, merge)


def _report_open(session) -> None:
    for st in session.shards:
        if st.took_over is not None:
            err_console.print(f"{st.path.name}: took over the lock of a reviewer that is gone "
                              f"({st.took_over.describe()})", highlight=False)
        if st.replayed:
            lost = "; the last record was cut short (a stroke in progress) and dropped" if st.dropped_tail else ""
            err_console.print(f"{st.path.name}: resumed, {st.replayed} journal record(s) replayed{lost}",
                              highlight=False)


def _close(session, merge: bool) -> None:
    from rich.progress import Progress

    pending = session.pending
    with Progress(console=err_console, transient=True, disable=not (merge and pending)) as bar:
        task = bar.add_task("merging the review into the shards", total=None)
        session.close(merge=merge, progress=lambda k, n: bar.update(task, completed=k, total=n))
    c = session.counts()
    reviewed = len(session.frames) - c["unreviewed"]
    where = "merged into the shard files" if merge else "kept in the journals (--no-merge)"
    typer.echo(f"reviewed {reviewed}/{len(session.frames)} frames (accepted {c['accepted']}, edited {c['edited']}, "
               f"rejected {c['rejected']}); {pending} changed frame(s) {where}")


def register(app: typer.Typer) -> None:
    command(app, "review")(review)
