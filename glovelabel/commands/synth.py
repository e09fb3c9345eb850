"""``glovelabel synth``: render a synthetic coloured-glove RGBD recording with ground truth."""

from __future__ import annotations

from pathlib import Path

import typer

from glovelabel.cliutil import command


def synth(
    out: Path = typer.Argument(..., help="Output recording, .mov or .mkv (also writes OUT.gt.h5 and "
                                          "OUT.intrinsics.json beside it)."),
    frames: int = typer.Option(90, "--frames", "-n", help="Number of frames (30 fps)."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives identical files."),
    scene: str = typer.Option("easy", "--scene", help="Scene preset: easy, hard, or a stress scene (the easy "
                                                      "scene plus one condition): exposure-up, exposure-down, "
                                                      "flicker, lookalike-static, lookalike-moving, skin-glove, "
                                                      "sleeves."),
    stress: str = typer.Option("", "--stress", help="Stress conditions on top of the preset's, "
                                                     "KEY=VALUE[,KEY=VALUE] (ranges LO:HI), e.g. "
                                                     "'exposure_ramp=0.15,lookalike=static,lookalike_hue_offset=5:8'"
                                                     "; keys: glovelabel/synth/stress.py StressConfig."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing output files."),
    jobs: int = typer.Option(1, "--jobs", "-j", help="Render frames in this many processes "
                                                     "(same output for any value)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
) -> None:
    """Render a 640x480 30 fps synthetic recording of two gloved hands (colour H.264 + 16-bit
    depth in mm) in the container layout of docs/formats/recording.md, with ground-truth
    labels and joints in OUT.gt.h5."""
    from glovelabel.synth.recording import exit_cleanly_on_sigterm, synthesize

    exit_cleanly_on_sigterm()
    s = synthesize(out, frames, seed, scene, force=force, progress=not quiet, jobs=jobs, stress=stress)
    if not quiet:
        typer.echo(f"wrote {s['recording']} ({s['frames']} frames, {s['frames_per_s']:.2f} frames/s), "
                   f"{s['gt']}, {s['intrinsics']}; hands visible: left {s['visible_fraction']['left']:.0%}, "
                   f"right {s['visible_fraction']['right']:.0%}")


def register(app: typer.Typer) -> None:
    command(app, "synth")(synth)
