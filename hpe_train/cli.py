"""The ``hpe-train`` command. Each command group lives in ``hpe_train/commands/`` and
exposes ``register(app)``; torch is imported inside the commands, so ``--help`` is fast."""

from __future__ import annotations

import typer

from glovelabel.cliutil import main_for
from hpe_train import __version__
from hpe_train.commands import demo, fit, pose, profile, seg, synth

app = typer.Typer(
    name="hpe-train",
    help="Train and evaluate HandSeg (segmentation) and CrossInfoNet / CrossInfoMobileNet (3D pose).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"hpe-train {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """hpe_train: datasets, models, training, evaluation and reports."""


for _module in (synth, profile, seg, pose, fit, demo):
    _module.register(app)


def main() -> None:
    main_for(app)


if __name__ == "__main__":
    main()
