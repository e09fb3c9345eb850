"""``glovelabel seed`` (GrabCut colour model) and ``glovelabel ingest`` (recording -> shards)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

REC_HELP = "RGBD recording: .mov/.mkv/.mp4 container, Record3D .r3d, or a frame folder."


def _common_label_params(median: int, depth_min: float, depth_max: float, refine: str, depth_tol: float,
                         temporal: bool, adapt: bool, min_area: int):
    from glovelabel.label import LabelParams

    return LabelParams(median_ksize=median, depth_min_m=depth_min, depth_max_m=depth_max, refine=refine,
                       depth_tol_m=depth_tol, temporal=temporal, adapt=adapt, min_area_px=min_area)


def _parse_frames(text: str) -> tuple[int, ...]:
    from glovelabel.errors import ConfigError

    try:
        out = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"--seed-frames must be comma-separated frame indices, got {text!r}") from None
    if not out:
        raise ConfigError("--seed-frames is empty")
    return out


def _seed_spec(left: Optional[str], right: Optional[str], seed_frames: str, model: Optional[Path], swap: bool,
               left_hue: Optional[float]):
    from glovelabel.colour import parse_rect
    from glovelabel.errors import ConfigError
    from glovelabel.ingest import SeedSpec

    if left_hue is not None and not 0 <= left_hue < 180:
        raise ConfigError(f"--left-hue must be an OpenCV hue in [0, 180), got {left_hue}")
    return SeedSpec(model_file=str(model) if model else None,
                    left_rect=parse_rect(left, "--left") if left else None,
                    right_rect=parse_rect(right, "--right") if right else None,
                    seed_frames=_parse_frames(seed_frames), swap=swap, left_hue=left_hue)


def register(app: typer.Typer) -> None:
    @app.command("seed")
    def seed_cmd(
        recording: Path = typer.Argument(..., help=REC_HELP),
        left: Optional[str] = typer.Option(None, "--left", help="LEFT glove rectangle X,Y,W,H (pixels of the colour "
                                           "image; X column, Y row). Omit both for automatic proposal."),
        right: Optional[str] = typer.Option(None, "--right", help="RIGHT glove rectangle X,Y,W,H (pixels)."),
        seed_frames: str = typer.Option("0", "--seed-frames", help="Source frame indices GrabCut runs on, e.g. 0,5,10."),
        output: Optional[Path] = typer.Option(None, "-o", "--output",
                                              help="Colour model JSON to write (default: ./<rec-stem>.colour.json)."),
        swap: bool = typer.Option(False, "--swap", help="Exchange the LEFT and RIGHT gloves."),
        left_hue: Optional[float] = typer.Option(None, "--left-hue", help="Automatic proposal: the glove nearest "
                                                 "this OpenCV hue (0..179) is LEFT."),
        intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy override (pixels)."),
        depth_scale: Optional[float] = typer.Option(None, "--depth-scale", help="Raw depth units per metre."),
        intrinsics_file: Optional[Path] = typer.Option(None, "--intrinsics-file", help="Intrinsics JSON (pixels)."),
        depth_min: float = typer.Option(0.15, "--depth-min", help="R_D lower bound, metres."),
        depth_max: float = typer.Option(1.5, "--depth-max", help="R_D upper bound, metres."),
        force: bool = typer.Option(False, "--force", help="Overwrite an existing model file."),
    ) -> None:
        """Build the glove colour model (§3.2): GrabCut in each rectangle on the seed frames, HSV
        range per glove from robust percentiles (hue circular, so red wraps). Without rectangles
        the two glove colours are proposed automatically."""
        from glovelabel.errors import InputError
        from glovelabel.ingest import IngestOptions, build_model, describe_model, open_recording_for, sanitise_id
        from glovelabel.label import LabelParams

        spec = _seed_spec(left, right, seed_frames, None, swap, left_hue)
        params = LabelParams(depth_min_m=depth_min, depth_max_m=depth_max)
        out = output or Path(f"{sanitise_id(recording.stem)}.colour.json")
        if out.exists() and not force:
            raise InputError(out, "already exists (pass --force to overwrite)")
        opts = IngestOptions(intrinsics=intrinsics, depth_scale=depth_scale,
                             intrinsics_file=str(intrinsics_file) if intrinsics_file else None)
        with open_recording_for(recording, opts) as rec:
            model = build_model(recording, rec, spec, params, typer.echo)
        model.save(out)
        typer.echo(describe_model(model))
        typer.echo(f"wrote {out}")

    @app.command("ingest")
    def ingest_cmd(
        recording: Path = typer.Argument(..., help=REC_HELP),
        output: Optional[Path] = typer.Option(None, "-o", "--output",
                                              help="Shard folder (default: ./<recording-id>.shards in the current directory)."),
        model: Optional[Path] = typer.Option(None, "--model", help="Colour model JSON (from `glovelabel seed`)."),
        left: Optional[str] = typer.Option(None, "--left", help="LEFT glove rectangle X,Y,W,H (pixels) for GrabCut "
                                           "seeding. Without --left/--right/--model the colours are proposed."),
        right: Optional[str] = typer.Option(None, "--right", help="RIGHT glove rectangle X,Y,W,H (pixels)."),
        seed_frames: str = typer.Option("0", "--seed-frames", help="Source frame indices for GrabCut seeding."),
        swap: bool = typer.Option(False, "--swap", help="Exchange the LEFT and RIGHT gloves."),
        left_hue: Optional[float] = typer.Option(None, "--left-hue", help="Automatic proposal: the glove nearest "
                                                 "this OpenCV hue (0..179) is LEFT."),
        every: int = typer.Option(1, "--every", help="Keep every N-th source frame."),
        start: int = typer.Option(0, "--start", help="First source frame index."),
        end: Optional[int] = typer.Option(None, "--end", help="Stop before this source frame index."),
        shard_frames: int = typer.Option(1000, "--shard-frames", help="Frames per shard."),
        subject: str = typer.Option("unknown", "--subject", help="Subject id (for leave-one-subject-out splits)."),
        recording_id: Optional[str] = typer.Option(None, "--recording-id",
                                                   help="Recording id (default: the file stem)."),
        force: bool = typer.Option(False, "--force", help="Overwrite shards made from another source or "
                                   "other parameters."),
        intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy override (pixels)."),
        depth_scale: Optional[float] = typer.Option(None, "--depth-scale", help="Raw depth units per metre "
                                                    "(1000 = mm)."),
        intrinsics_file: Optional[Path] = typer.Option(None, "--intrinsics-file", help="Intrinsics JSON "
                                                       "({fx, fy, cx, cy, width, height}, pixels)."),
        color_format: str = typer.Option("jpeg", "--color-format", help="Colour stored for review: jpeg, raw, none."),
        min_confidence: int = typer.Option(0, "--min-confidence", help="Record3D .r3d: treat depth below this "
                                           "confidence (0 low, 1 medium, 2 high) as invalid; 0 keeps all."),
        median: int = typer.Option(5, "--median", help="Median blur kernel, pixels (odd; 1 = off)."),
        depth_min: float = typer.Option(0.15, "--depth-min", help="R_D lower bound, metres."),
        depth_max: float = typer.Option(1.5, "--depth-max", help="R_D upper bound, metres."),
        refine: str = typer.Option("depth", "--refine", help="Mask refinement: none (§3.2), depth, grabcut."),
        depth_tol: float = typer.Option(0.10, "--depth-tol", help="--refine depth: max distance from the "
                                        "blob's median depth, metres."),
        temporal: bool = typer.Option(False, "--temporal/--no-temporal", help="Keep the blob overlapping the "
                                      "previous frame's (instead of the largest)."),
        adapt: bool = typer.Option(False, "--adapt/--no-adapt", help="Re-estimate S/V bounds per frame "
                                   "(lighting changes; can lock onto same-coloured clutter)."),
        min_area: int = typer.Option(0, "--min-area", help="Drop blobs smaller than this many pixels."),
        serial: bool = typer.Option(False, "--serial", help="Decode, label and write on one thread."),
        workers: Optional[int] = typer.Option(None, "--workers", help="Labelling threads (default: one per "
                                              "core, at most 4; 1 with --temporal/--adapt)."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ) -> None:
        """Auto-label a coloured-glove RGBD recording (§3.2) into HDF5 shards DIR/<rec>-NNNNN.h5,
        plus the colour model DIR/<rec>.colour.json and a manifest. A rerun after a kill resumes."""
        from glovelabel.errors import ConfigError
        from glovelabel.ingest import IngestOptions, describe_model, ingest

        if color_format not in ("jpeg", "raw", "none"):
            raise ConfigError(f"--color-format must be jpeg, raw or none, got {color_format!r}")
        params = _common_label_params(median, depth_min, depth_max, refine, depth_tol, temporal, adapt, min_area)
        spec = _seed_spec(left, right, seed_frames, model, swap, left_hue)
        opts = IngestOptions(out_dir=str(output) if output else None, start=start, end=end, every=every,
                             shard_frames=shard_frames, subject_id=subject, recording_id=recording_id, force=force,
                             intrinsics=intrinsics, depth_scale=depth_scale, color_format=color_format,
                             intrinsics_file=str(intrinsics_file) if intrinsics_file else None,
                             min_confidence=min_confidence, label=params, threads=not serial, workers=workers)
        res = ingest(recording, opts, spec, progress=progress, log=lambda s: typer.echo(s, err=True))
        if res.already_complete:
            typer.echo(f"{res.out_dir}: already complete ({len(res.shards)} shard(s), {res.n_frames} frames); "
                       "nothing to do (pass --force to redo)")
            return
        typer.echo(describe_model(res.model))
        typer.echo(f"wrote {len(res.shards) - res.n_resumed_shards} shard(s) ({res.n_written} frames, "
                   f"{res.fps:.0f} frames/s) to {res.out_dir}"
                   + (f"; kept {res.n_resumed_shards} complete shard(s) from an earlier run" if res.n_resumed_shards
                      else ""))
        typer.echo(f"undecodable packets skipped: {res.n_skipped}")
        typer.echo(f"colour model: {res.model_path}")
