"""``hpe-train profile``: parameters, mult-adds and CPU latency of any registered model."""

from __future__ import annotations

import json

import typer

from glovelabel.cliutil import command


def profile(
    model: str = typer.Argument(None, help="Registered model name, e.g. handseg-8 (omit with --list)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
    list_: bool = typer.Option(False, "--list", help="List the registered model names."),
    batch: int = typer.Option(1, min=1, help="Batch size for the latency measurement."),
    iters: int = typer.Option(20, min=0, help="Timed iterations (0 skips latency)."),
    threads: int = typer.Option(1, min=1, help="CPU threads for the latency measurement."),
) -> None:
    """Print params, mult-adds (at the model's default input size) and CPU ms/sample."""
    from glovelabel.errors import ConfigError
    from hpe_train.models.registry import list_models
    from hpe_train.profiling import profile_model

    if list_:
        for name in list_models():
            typer.echo(name)
        return
    if not model:
        raise ConfigError("give a model name (see `hpe-train profile --list`)")
    p = profile_model(model, batch=batch, iters=iters, threads=threads)
    if as_json:
        typer.echo(json.dumps(p.to_dict()))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{p.model} @ {'x'.join(map(str, p.input_shape))}")
    for col in ("params", "mult-adds", f"ms/sample (batch {p.batch}, {p.threads} thread)"):
        t.add_column(col, justify="right")
    t.add_row(f"{p.params:,}", f"{p.mult_adds / 1e6:.2f} M", f"{p.ms_per_sample:.2f}")
    Console().print(t)


def register(app: typer.Typer) -> None:
    command(app, "profile")(profile)
