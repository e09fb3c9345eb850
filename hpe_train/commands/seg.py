"""Command group (filled in by its owner). ``register(app)`` adds the commands to the CLI."""

import typer


def register(app: typer.Typer) -> None:
    pass
