"""``hpe-train fit``: the PSO hand-model fit (thesis §4) over seg shards or a recording -> OUT/joints.jsonl."""

from __future__ import annotations

from pathlib import Path

import typer

from glovelabel.cliutil import command


def fit(
    inputs: list[Path] = typer.Argument(..., help="Seg shards (files, folders or manifest.json files: their labels "
                                        "give the hands), or one input of `hpe-train demo` (a recording, a depth "
                                        "PNG folder: the shipped HandSeg finds the hands)."),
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
    seg_model: Path = typer.Option(None, help="HandSeg checkpoint for a recording input (default: the shipped one)."),
    depth_scale: float = typer.Option(None, help="Depth PNG units per metre (depth PNG folders; default 1000)."),
    intrinsics: str = typer.Option(None, help="fx,fy,cx,cy in pixels (depth PNG folders: required)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
) -> None:
    """Fit the SDF hand model to every hand of every frame of seg shards by particle swarm optimisation (thesis §4; docs/fit.md). The labels give each hand's pixels and side (1 left, 2 right); a right hand is mirrored onto the model. Given a recording or a depth PNG folder instead (anything `hpe-train demo` reads), the shipped HandSeg finds the hands: it is `hpe-train demo --estimator pso` with these fit options, without the video.

    Writes OUT/joints.jsonl (DESIGN §11): per frame the hands sorted by pixel count, each with 21 joints in camera mm and pixels, a score, the 26 model parameters and the penalty terms; a frame or hand that cannot be fitted gets a failure reason. Nothing is written, and the exit code is 2, when no hand can be fitted at all.
    """
    from hpe_train.fit.run import fit_shards, is_shard_input, make_config

    cfg = make_config(preset, iterations=iterations, rigid_particles=rigid_particles,
                      finger_particles=finger_particles, all_iterations=all_iterations,
                      all_particles=all_particles, radius=radius,
                      weights={"intersection": w_intersection, "smooth": w_smooth, "silhouette": w_silhouette},
                      seed=seed, refine_iterations=refine_iterations, reinit_above_mm=reinit_above_mm,
                      scale=scale, from_scratch=from_scratch or None, threads=threads)
    if len(inputs) == 1 and not is_shard_input(inputs[0]):
        s = fit_recording(inputs[0], out, cfg, preset, seg_model=seg_model, depth_scale=depth_scale,
                          intrinsics=intrinsics, force=force, quiet=quiet)
        if not quiet:
            typer.echo(f"{s['frames']} frames, {s['hands']} hands fitted; failures: "
                       f"{', '.join(f'{k} {v}' for k, v in sorted(s['failures'].items())) or 'none'}")
            typer.echo(f"joints:  {s['outputs']['joints']}")
        return
    fit_shards(inputs, out, cfg, force=force, progress=not quiet, log=None if quiet else typer.echo)


def fit_recording(path: Path, out_dir: Path, config, preset: str, *, seg_model=None, depth_scale=None,
                  intrinsics=None, force: bool = False, quiet: bool = False) -> dict:
    """``hpe-train fit`` on one input of the demo (a recording, a depth PNG folder): the demo's
    pipeline with the shipped (or ``seg_model``) HandSeg finding the hands and this fit as the
    estimator; OUT gets the demo's joints.jsonl, stills and summary (no video). Here, in the
    command, because the demo already uses the fit package (no import circle)."""
    from hpe_train.infer.demo import DemoOptions, run_demo

    opts = DemoOptions(seg_model=str(seg_model) if seg_model else None, estimator="pso", fit_preset=preset,
                       fit_config=config, depth_scale=depth_scale, intrinsics=intrinsics, video=False,
                       force=force, progress=not quiet)
    return run_demo(path, out_dir, opts)


def register(app: typer.Typer) -> None:
    command(app, "fit")(fit)
