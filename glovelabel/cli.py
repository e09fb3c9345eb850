"""The ``glovelabel`` command. Each command group lives in ``glovelabel/commands/`` and
exposes ``register(app)``; heavy imports happen inside the commands, so ``--help`` is fast."""

from __future__ import annotations

import typer

from glovelabel import __version__
from glovelabel.cliutil import main_for
from glovelabel.commands import ingest, review, shards, synth

app = typer.Typer(
    name="glovelabel",
    help="Turn coloured-glove RGBD recordings into hand-segmentation datasets (HDF5 shards).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"glovelabel {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """glovelabel: RGBD readers, glove colour model, auto-labelling, shards."""


for _module in (synth, ingest, shards, review):
    _module.register(app)


def main() -> None:
    main_for(app)


if __name__ == "__main__":
    main()
