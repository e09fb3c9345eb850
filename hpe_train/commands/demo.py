"""``hpe-train demo``: depth in, 3D joints and an overlay video out (docs/demo.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from glovelabel.cliutil import command


def demo(
    input_path: Path = typer.Argument(..., metavar="INPUT", help="A recording (anything `glovelabel` reads), a seg "
                                      "shard / folder of shards / manifest.json, or a folder of 16-bit depth PNGs."),
    out: Path = typer.Option(..., "-o", "--out", help="Output folder (joints.jsonl, overlay.mp4, stills/, "
                             "summary.json)."),
    seg_model: Optional[Path] = typer.Option(None, "--seg-model", help="HandSeg checkpoint (default: the shipped "
                                             "models/handseg-8.pt)."),
    pose_model: Optional[Path] = typer.Option(None, "--pose-model", help="Pose checkpoint (default: the shipped "
                                              "models/crossinfomobilenet-640.pt)."),
    estimator: str = typer.Option("network", "--estimator", help="network (the pose network) or pso (fit the "
                                  "hand model to each hand's point cloud, thesis §4; slow: ~0.1-0.3 s per hand)."),
    fit_preset: str = typer.Option("refined", "--fit-preset", help="With --estimator pso: thesis (§4 as written) "
                                   "or refined (see docs/fit.md)."),
    backend: str = typer.Option("torch", "--backend", help="torch or onnx (ONNX Runtime, exported in memory)."),
    smooth: bool = typer.Option(False, "--smooth", help="One Euro temporal smoothing of the joints (off by default)."),
    depth_scale: Optional[float] = typer.Option(None, "--depth-scale", help="Raw depth units per metre (1000 = mm) "
                                                "for inputs whose metadata does not say, e.g. depth PNG folders."),
    intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy in pixels, for inputs "
                                             "without calibration (required for depth PNG folders)."),
    max_frames: int = typer.Option(0, "--max-frames", min=0, help="Process only the first N frames (0: all)."),
    stills: int = typer.Option(4, "--stills", min=0, help="PNG stills of the overlay, evenly spaced."),
    threads: int = typer.Option(0, "--threads", min=0, help="CPU threads for the networks (0: the default)."),
    video: bool = typer.Option(True, "--video/--no-video", help="Write overlay.mp4."),
    force: bool = typer.Option(False, "--force", help="Replace a previous demo in --out."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Detect both hands in every depth frame (HandSeg, component vote), estimate 21 3D joints per hand (CrossInfoMobileNet on the thesis's 175 mm crop; left hands mirrored), and write joints.jsonl (one JSON line per frame, layout in docs/demo.md), overlay.mp4 with the thesis's Figure 22 panels, a few PNG stills and summary.json with per-stage times. A frame without a usable hand says why: no_hand, com_invalid, hand_at_border or crop_empty.

    The networks need no colour: depth alone is enough. Default models: the ones shipped in models/ (see docs/models.md).
    """
    from hpe_train.infer.demo import DemoOptions, run_demo

    opts = DemoOptions(seg_model=str(seg_model) if seg_model else None,
                       pose_model=str(pose_model) if pose_model else None, estimator=estimator,
                       fit_preset=fit_preset, backend=backend, smooth=smooth,
                       depth_scale=depth_scale, intrinsics=intrinsics, max_frames=max_frames, stills=stills,
                       threads=threads, video=video, force=force, progress=not quiet)
    s = run_demo(input_path, out, opts)
    ms = s["ms_per_frame"]
    typer.echo(f"{s['frames']} frames, {s['with_hand']} with a hand, {s['hands']} hands; failures: "
               f"{', '.join(f'{k} {v}' for k, v in sorted(s['failures'].items())) or 'none'}")
    typer.echo("ms/frame: " + ", ".join(f"{k.removesuffix('_ms')} {v:.1f}" for k, v in ms.items()))
    typer.echo(f"joints:  {s['outputs']['joints']}")
    if s["outputs"]["overlay"]:
        typer.echo(f"overlay: {s['outputs']['overlay']}")
    if s["outputs"]["stills"]:
        typer.echo(f"stills:  {Path(s['outputs']['stills'][0]).parent}/ ({len(s['outputs']['stills'])} PNG)")
    typer.echo(f"summary: {Path(out) / 'summary.json'}")


def register(app: typer.Typer) -> None:
    command(app, "demo")(demo)
