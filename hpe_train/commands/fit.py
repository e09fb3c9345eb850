"""``hpe-train fit``: the PSO hand-model fit (thesis §4) over seg shards -> OUT/joints.jsonl."""

from __future__ import annotations

from pathlib import Path

import typer

from glovelabel.cliutil import command


def fit(
    inputs: list[Path] = typer.Argument(..., help="Seg shards: files, folders or manifest.json files."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (gets joints.jsonl)."),
    preset: str = typer.Option("refined", help="'thesis' (§4 as written: eq. 6 only) or 'refined' "
                                               "(+ intersection, smoothness, silhouette terms, LM, re-init)."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same file."),
    iterations: int = typer.Option(20, help="PSO iterations of each position / rotation / finger stage."),
    rigid_particles: int = typer.Option(10, help="Particles of the position and rotation stages."),
    finger_particles: int = typer.Option(15, help="Particles of each finger stage."),
    all_iterations: int = typer.Option(20, help="Iterations of the final all-parameter stage (0: none)."),
    all_particles: int = typer.Option(15, help="Particles of the final all-parameter stage."),
    radius: float = typer.Option(0.3, help="Start radius of the [0, 1] parameters around the last fit."),
    w_intersection: float = typer.Option(None, help="Weight of the finger self-intersection term."),
    w_smooth: float = typer.Option(None, help="Weight of the time-wise smoothness term."),
    w_silhouette: float = typer.Option(None, help="Weight of the silhouette term."),
    refine_iterations: int = typer.Option(None, help="Levenberg-Marquardt steps after PSO (0: none)."),
    reinit_above_mm: float = typer.Option(None, help="Re-fit from scratch when the data term exceeds this (mm)."),
    scale: float = typer.Option(None, help="The hand's scale (1 = the default model); default: estimated."),
    from_scratch: bool = typer.Option(False, help="Start every frame from the rest pose."),
    threads: int = typer.Option(1, help="Threads per penalty evaluation (1 or 2)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing OUT/joints.jsonl."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
) -> None:
    """Fit the SDF hand model to every hand of every frame of seg shards by particle swarm optimisation (thesis §4; docs/fit.md). The labels give each hand's pixels and side (1 left, 2 right); a right hand is mirrored onto the model.

    Writes OUT/joints.jsonl (DESIGN §11): per frame the hands sorted by pixel count, each with 21 joints in camera mm and pixels, a score, the 26 model parameters and the penalty terms; a frame or hand that cannot be fitted gets a failure reason. Nothing is written, and the exit code is 2, when no hand can be fitted at all.
    """
    from hpe_train.fit.run import fit_shards, make_config

    cfg = make_config(preset, iterations=iterations, rigid_particles=rigid_particles,
                      finger_particles=finger_particles, all_iterations=all_iterations,
                      all_particles=all_particles, radius=radius,
                      weights={"intersection": w_intersection, "smooth": w_smooth, "silhouette": w_silhouette},
                      seed=seed, refine_iterations=refine_iterations, reinit_above_mm=reinit_above_mm,
                      scale=scale, from_scratch=from_scratch or None, threads=threads)
    fit_shards(inputs, out, cfg, force=force, progress=not quiet, log=None if quiet else typer.echo)


def register(app: typer.Typer) -> None:
    command(app, "fit")(fit)
