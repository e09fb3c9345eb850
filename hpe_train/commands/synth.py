"""``hpe-train synth-msra``: a synthetic hand-pose dataset in the exact MSRA15 format."""

from __future__ import annotations

from pathlib import Path

import typer

from glovelabel.cliutil import command


def synth_msra(
    out_dir: Path = typer.Argument(..., help="Output folder (gets P0..P{K-1}/<gesture>/...)."),
    subjects: int = typer.Option(3, "--subjects", "-k", help="Number of subjects K (hand shapes)."),
    gestures: int = typer.Option(17, "--gestures", "-g", help="Number of gestures G: the first G of "
                                                               "1..9, I, IP, L, MP, RP, T, TIP, Y."),
    frames: int = typer.Option(20, "--frames", "-f", help="Frames per gesture F."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives identical files."),
    y_convention: str = typer.Option("up", "--y-convention",
                                     help="Sign of the stored y: 'up' (v = cy - f*y/z, like the real "
                                          "MSRA15 files) or 'down' (v = cy + f*y/z)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing non-empty OUT_DIR."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
) -> None:
    """Render one right hand per frame (320x240, fx=fy=241.42, cx=160, cy=120) and write
    NNNNNN_depth.bin + joint.txt exactly as MSRA15 stores them (docs/formats/msra.md)."""
    from hpe_train.synth_msra import write_msra_dataset

    s = write_msra_dataset(out_dir, subjects, gestures, frames, seed, y_convention=y_convention,
                           progress=not quiet, force=force)
    if not quiet:
        typer.echo(f"wrote {s['out_dir']}: {s['subjects']} subjects x {len(s['gestures'])} gestures x "
                   f"{s['frames_per_gesture']} frames = {s['total_frames']} frames, y {s['y_convention']}, "
                   f"{s['seconds']:.1f} s")


def register(app: typer.Typer) -> None:
    command(app, "synth-msra")(synth_msra)
