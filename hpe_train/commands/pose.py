"""``hpe-train import-msra`` and the ``hpe-train pose`` group (train, eval, loo, report)."""

from __future__ import annotations

from pathlib import Path

import typer


def _split(text: str | None) -> list[str] | None:
    if not text:
        return None
    return [t.strip() for t in text.split(",") if t.strip()]


def register(app: typer.Typer) -> None:
    @app.command("import-msra")
    def import_msra(
        root: Path = typer.Argument(..., help="MSRA15 root folder holding P0..P8 (or a synthetic copy)."),
        out: Path = typer.Option(..., "-o", "--out", help="Output folder for the pose shards (one .h5 per subject)."),
        subjects: str = typer.Option(None, help="Comma-separated subjects to import, e.g. P0,P1 (default: all)."),
        y_convention: str = typer.Option("auto", help="Sign of the stored y: auto (detect), up or down. "
                                                      "An explicit value is still checked against the depth."),
        force: bool = typer.Option(False, "--force", help="Overwrite existing shards."),
        progress: bool = typer.Option(True, help="Show a progress bar."),
    ) -> None:
        """Import MSRA15 (depth .bin + joint.txt) into pose shards; prints the detected y convention."""
        from hpe_train.pose.msra import import_msra as run

        res = run(root, out, _split(subjects), force=force, y_convention=y_convention, progress=progress,
                  log=typer.echo)
        typer.echo(f"wrote {len(res.shards)} shard(s), {res.frames} frames, to {out}")

    pose = typer.Typer(help="3D hand pose: train, evaluate, leave-one-subject-out, reports.",
                       no_args_is_help=True)
    app.add_typer(pose, name="pose")
    _register_pose(pose)


def _register_pose(pose: typer.Typer) -> None:
    pass
