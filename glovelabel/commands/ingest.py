"""``glovelabel seed`` (GrabCut colour model) and ``glovelabel ingest`` (recording -> shards).

The options both commands take (how to open the recording, how to seed the glove colours, the
depth range R_D) are declared once below; the labelling options only ``ingest`` takes sit with them
because they mirror :class:`glovelabel.label.LabelParams` field by field.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from glovelabel.cliutil import command

REC_HELP = ("RGBD recording: .mov/.mkv/.mp4 container, RealSense .bag or ROS 2 bag folder, Record3D .r3d, or a "
            "frame folder.")
RECORDING = typer.Argument(..., help=REC_HELP)

# Opening the recording (seed and ingest).
INTRINSICS = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy override (pixels).")
DEPTH_SCALE = typer.Option(None, "--depth-scale", help="Raw depth units per metre (1000 = mm).")
INTRINSICS_FILE = typer.Option(None, "--intrinsics-file",
                               help="Intrinsics JSON ({fx, fy, cx, cy, width, height}, pixels).")
COLOR_TOPIC = typer.Option(None, "--color-topic", help="ROS bags: the colour image topic (default: the RealSense "
                           "layout's).")
DEPTH_TOPIC = typer.Option(None, "--depth-topic", help="ROS bags: the depth image topic (default: the RealSense "
                           "layout's; aligned_depth_to_color is used as it is).")

# Colour seeding (seed and ingest).
LEFT_RECT = typer.Option(None, "--left", help="LEFT glove rectangle X,Y,W,H for GrabCut seeding (pixels of the "
                         "colour image; X column, Y row). Without --left and --right the two glove colours "
                         "are proposed automatically.")
RIGHT_RECT = typer.Option(None, "--right", help="RIGHT glove rectangle X,Y,W,H (pixels).")
SEED_FRAMES = typer.Option("0", "--seed-frames", help="Source frame indices GrabCut runs on, e.g. 0,5,10.")
SWAP = typer.Option(False, "--swap", help="Exchange the LEFT and RIGHT gloves.")
LEFT_HUE = typer.Option(None, "--left-hue", help="Automatic proposal: the glove nearest this OpenCV hue "
                        "(0..179) is LEFT.")

# Depth range R_D (seed and ingest) and the rest of the labelling parameters (ingest).
DEPTH_MIN = typer.Option(0.15, "--depth-min", help="R_D lower bound, metres.")
DEPTH_MAX = typer.Option(1.5, "--depth-max", help="R_D upper bound, metres.")
MEDIAN = typer.Option(5, "--median", help="Median blur kernel, pixels (odd; 1 = off).")
REFINE = typer.Option("depth", "--refine", help="Mask refinement: none (§3.2), depth, grabcut.")
DEPTH_TOL = typer.Option(0.10, "--depth-tol", help="--refine depth: max distance from the blob's median "
                         "depth, metres.")
TEMPORAL = typer.Option(False, "--temporal/--no-temporal", help="Keep the blob overlapping the previous "
                        "frame's (instead of the largest).")
ADAPT = typer.Option(False, "--adapt/--no-adapt", help="Re-estimate S/V bounds per frame (lighting changes; "
                     "can lock onto same-coloured clutter).")
MIN_AREA = typer.Option(0, "--min-area", help="Drop blobs smaller than this many pixels.")
CORE_MIN = typer.Option(0.0, "--core-min", help="--colour chroma: drop a blob with under this fraction of its "
                        "pixels in the central half of the glove's hue interval (0 = off).")
COLOUR = typer.Option("chroma", "--colour", help="Colour test: chroma (hue and saturation, V only a lower bound: "
                      "holds when the exposure changes) or box (the seeded HSV box, §3.2).")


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


def seed(
    recording: Path = RECORDING,
    left: Optional[str] = LEFT_RECT,
    right: Optional[str] = RIGHT_RECT,
    seed_frames: str = SEED_FRAMES,
    output: Optional[Path] = typer.Option(None, "-o", "--output",
                                          help="Colour model JSON to write (default: ./<rec-stem>.colour.json)."),
    swap: bool = SWAP,
    left_hue: Optional[float] = LEFT_HUE,
    intrinsics: Optional[str] = INTRINSICS,
    depth_scale: Optional[float] = DEPTH_SCALE,
    intrinsics_file: Optional[Path] = INTRINSICS_FILE,
    color_topic: Optional[str] = COLOR_TOPIC,
    depth_topic: Optional[str] = DEPTH_TOPIC,
    depth_min: float = DEPTH_MIN,
    depth_max: float = DEPTH_MAX,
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
                         intrinsics_file=str(intrinsics_file) if intrinsics_file else None,
                         color_topic=color_topic, depth_topic=depth_topic)
    with open_recording_for(recording, opts) as rec:
        model = build_model(recording, rec, spec, params, typer.echo)
    model.save(out)
    typer.echo(describe_model(model))
    typer.echo(f"wrote {out}")


def ingest(
    recording: Path = RECORDING,
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Shard folder (default: "
                                          "./<recording-id>.shards in the current directory)."),
    model: Optional[Path] = typer.Option(None, "--model", help="Colour model JSON (from `glovelabel seed`), used "
                                         "instead of seeding."),
    left: Optional[str] = LEFT_RECT,
    right: Optional[str] = RIGHT_RECT,
    seed_frames: str = SEED_FRAMES,
    swap: bool = SWAP,
    left_hue: Optional[float] = LEFT_HUE,
    every: int = typer.Option(1, "--every", help="Keep every N-th source frame."),
    start: int = typer.Option(0, "--start", help="First source frame index."),
    end: Optional[int] = typer.Option(None, "--end", help="Stop before this source frame index."),
    shard_frames: int = typer.Option(1000, "--shard-frames", help="Frames per shard."),
    subject: str = typer.Option("unknown", "--subject", help="Subject id (for leave-one-subject-out splits)."),
    recording_id: Optional[str] = typer.Option(None, "--recording-id", help="Recording id (default: the file stem)."),
    force: bool = typer.Option(False, "--force", help="Overwrite shards made from another source or other "
                               "parameters."),
    intrinsics: Optional[str] = INTRINSICS,
    depth_scale: Optional[float] = DEPTH_SCALE,
    intrinsics_file: Optional[Path] = INTRINSICS_FILE,
    color_topic: Optional[str] = COLOR_TOPIC,
    depth_topic: Optional[str] = DEPTH_TOPIC,
    color_format: str = typer.Option("jpeg", "--color-format", help="Colour stored for review: jpeg, raw, none."),
    min_confidence: int = typer.Option(0, "--min-confidence", help="Record3D .r3d: treat depth below this "
                                       "confidence (0 low, 1 medium, 2 high) as invalid; 0 keeps all."),
    median: int = MEDIAN,
    depth_min: float = DEPTH_MIN,
    depth_max: float = DEPTH_MAX,
    refine: str = REFINE,
    depth_tol: float = DEPTH_TOL,
    temporal: bool = TEMPORAL,
    adapt: bool = ADAPT,
    min_area: int = MIN_AREA,
    colour: str = COLOUR,
    core_min: float = CORE_MIN,
    serial: bool = typer.Option(False, "--serial", help="Decode, label and write on one thread."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Labelling threads (default: one per core, at "
                                          "most 4; 1 with --temporal/--adapt)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    allow_truncated: bool = typer.Option(False, "--allow-truncated", help="Accept a recording that ends before its "
                                         "header says (cut off mid-stream): its decodable frames become a complete "
                                         "run and the run record notes the cut. Without it such a run stops "
                                         "unfinished with exit code 2."),
) -> None:
    """Auto-label a coloured-glove RGBD recording (§3.2) into HDF5 shards DIR/<rec>-NNNNN.h5,
    plus the colour model DIR/<rec>.colour.json and a manifest. A rerun after a kill resumes."""
    from glovelabel.errors import ConfigError
    from glovelabel.ingest import IngestOptions
    from glovelabel.ingest import ingest as run_ingest
    from glovelabel.label import LabelParams

    if color_format not in ("jpeg", "raw", "none"):
        raise ConfigError(f"--color-format must be jpeg, raw or none, got {color_format!r}")
    params = LabelParams(median_ksize=median, depth_min_m=depth_min, depth_max_m=depth_max, refine=refine,
                         depth_tol_m=depth_tol, temporal=temporal, adapt=adapt, min_area_px=min_area,
                         colour=colour, core_min=core_min)
    spec = _seed_spec(left, right, seed_frames, model, swap, left_hue)
    opts = IngestOptions(out_dir=str(output) if output else None, start=start, end=end, every=every,
                         shard_frames=shard_frames, subject_id=subject, recording_id=recording_id, force=force,
                         intrinsics=intrinsics, depth_scale=depth_scale, color_format=color_format,
                         intrinsics_file=str(intrinsics_file) if intrinsics_file else None,
                         min_confidence=min_confidence, color_topic=color_topic, depth_topic=depth_topic,
                         label=params, threads=not serial, workers=workers, allow_truncated=allow_truncated)
    res = run_ingest(recording, opts, spec, progress=progress, log=lambda s: typer.echo(s, err=True))
    _report(res)


def _report(res) -> None:
    """Print the outcome of :func:`glovelabel.ingest.ingest` (an ``IngestResult``)."""
    from glovelabel.ingest import describe_model

    if res.already_complete:
        typer.echo(f"{res.out_dir}: already complete ({len(res.shards)} shard(s), {res.n_frames} frames); "
                   "nothing to do (pass --force to redo)")
        return
    resumed = (f"; kept {res.n_resumed_shards} complete shard(s) from an earlier run" if res.n_resumed_shards
               else "")
    typer.echo(describe_model(res.model))
    typer.echo(f"wrote {len(res.shards) - res.n_resumed_shards} shard(s) ({res.n_written} frames, "
               f"{res.fps:.0f} frames/s) to {res.out_dir}{resumed}")
    typer.echo(f"undecodable packets skipped: {res.n_skipped}")
    if res.truncation:
        typer.echo(f"recording truncated (accepted with --allow-truncated): {res.truncation}")
    typer.echo(f"colour model: {res.model_path}")
    for line in res.warnings:
        typer.echo(f"warning: {line}", err=True)
    if res.warnings:
        typer.echo("check these frames in `glovelabel review` (see docs/ingest.md, quality signals)", err=True)


def register(app: typer.Typer) -> None:
    command(app, "seed")(seed)
    command(app, "ingest")(ingest)
