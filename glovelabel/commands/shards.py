"""Shard commands: ``validate``, ``info``, ``export`` and ``manifest``.

Heavy modules (h5py, cv2, numpy) are imported inside the commands so ``--help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import List

import typer

from glovelabel.cliutil import command, fail

SHARDS_ARG = typer.Argument(..., help="Shard files (*.h5), directories of shards, or manifest.json files.",
                            show_default=False)
ALLOW_INCOMPLETE = typer.Option(False, "--allow-incomplete", help="Use a set of shards that is not complete (an "
                                "unfinished or killed ingest, a partial file, a live writer, a stale run record or "
                                "manifest) instead of refusing it; what is missing is printed as a warning.")


def _warn_incomplete(problems: list[str]) -> None:
    from glovelabel.cliutil import err_console
    from rich.markup import escape

    err_console.print(f"[bold yellow]warning:[/] incomplete shard set ({len(problems)} problem(s)):", markup=True)
    for q in problems:
        err_console.print(f"  {escape(q)}", markup=True)


def validate(
    shards: List[Path] = typer.Argument(..., help="Shard files (*.h5, *.h5.partial), directories of shards or manifest.json files.",
                                        show_default=False),
    quick: bool = typer.Option(False, "--quick", help="Skip decompressing every depth and label chunk (checks "
                               "layout and metadata only)."),
) -> None:
    """Check shards against the glovelabel.seg schema: prints OK or one line per problem.

    A folder or manifest is also checked as a set: its run record must say the ingest finished
    and pin every shard it lists (frame count, source frames, metadata), no partial file or live
    writer may be there, and a manifest must say complete and match its shards.

    Exit code 0 if every shard is valid and the set complete, 2 otherwise.
    """
    from glovelabel.shards import validate_shard
    from glovelabel.shards.complete import set_problems

    paths = _validate_paths(shards)
    set_lines = set_problems(shards, paths)
    bad = 0
    for p in paths:
        problems = validate_shard(p, check_data=not quick)
        if problems:
            bad += 1
            for q in problems:
                typer.echo(f"{p}: {q}")
        else:
            typer.echo(f"{p}: OK" if not set_lines else f"{p}: valid shard, in an incomplete set (see below)")
    for q in set_lines:
        typer.echo(q)
    if bad or set_lines:
        what = [f"{bad} of {len(paths)} shard(s) invalid"] if bad else []
        what += [f"the set is incomplete ({len(set_lines)} problem(s))"] if set_lines else []
        raise fail("; ".join(what))


def _validate_paths(shards: List[Path]) -> list[Path]:
    from glovelabel.manifest import expand_shard_paths

    paths = []
    for p in shards:
        # Files given by name (a .partial too, reported incomplete) and missing paths are
        # validated as given, so one bad argument does not hide the report on the others.
        paths += expand_shard_paths([p], allow_incomplete=True) if p.is_dir() or p.suffix == ".json" else [p]
    unique: dict[Path, Path] = {}
    for p in paths:
        unique.setdefault(p.resolve(), p)  # de-duplicate, first mention wins
    return list(unique.values())


def info(
    shards: List[Path] = SHARDS_ARG,
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document (per-shard list + totals)."),
) -> None:
    """Summarise shards: frames, review status, class pixel fractions, ids, intrinsics, source.

    An incomplete set (an unfinished ingest, say) is summarised too, with a warning on stderr
    naming what is missing; --json then has "complete": false and the problems under "incomplete"."""
    import json

    from glovelabel.manifest import load_shards, shard_summary, summary_totals

    from rich.console import Console
    from rich.progress import track

    incomplete: list[str] = []

    def note(problems: list[str]) -> None:
        incomplete.extend(problems)
        _warn_incomplete(problems)

    loaded = load_shards(shards, allow_incomplete=True, on_incomplete=note)
    # Class fractions decompress every label chunk, which takes a while on big shards: show progress.
    summaries = [shard_summary(s) for s in track(loaded, description="reading labels",
                                                 console=Console(stderr=True), transient=True,
                                                 disable=len(loaded) < 2)]
    totals = summary_totals(summaries)
    if as_json:
        typer.echo(json.dumps({"shards": summaries, "totals": totals, "complete": not incomplete,
                               **({"incomplete": incomplete} if incomplete else {})}, indent=2))
        return
    _print_table(summaries, totals)


def export(
    shards: List[Path] = SHARDS_ARG,
    to: Path = typer.Option(..., "--to", help="Output directory (must be empty or new unless --force).",
                            show_default=False),
    fmt: str = typer.Option("png", "--format", help="png: depth/ labels/ color/ index.csv; handseg: images/ "
                            "masks/ with HandSeg's labels (1 right, 2 left)."),
    status: str = typer.Option("accepted,edited", "--status", help="Comma-separated review statuses to export "
                               "(unreviewed, accepted, rejected, edited)."),
    force: bool = typer.Option(False, "--force", help="Write into a non-empty directory, overwriting files."),
    allow_incomplete: bool = ALLOW_INCOMPLETE,
) -> None:
    """Export frames with the chosen review status as PNG images (depth in mm, labels, colour).

    The files are written into a hidden folder beside --to and moved into place only when all
    of them are: a failed export leaves --to as it was."""
    from glovelabel.errors import ConfigError
    from glovelabel.export import FORMATS, export_shards
    from glovelabel.manifest import load_shards
    from glovelabel.shards import Status

    if fmt not in FORMATS:
        raise ConfigError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    try:
        statuses = Status.parse_list(status)
    except ValueError as e:
        raise ConfigError(f"--status: {e}") from None
    loaded = load_shards(shards, allow_incomplete=allow_incomplete, on_incomplete=_warn_incomplete)
    res = export_shards(loaded, to, fmt, statuses, force=force)
    counts = ", ".join(f"{v} {k}" for k, v in res.status_counts.items() if v)
    typer.echo(f"exported {res.n_frames} frames ({counts}) as {fmt} to {res.out_dir}")


def manifest(
    directory: Path = typer.Argument(..., help="Directory holding shards (searched recursively).",
                                     show_default=False),
    sha256: bool = typer.Option(False, "--sha256", help="Also record each shard file's SHA-256 (reads all data)."),
    allow_incomplete: bool = typer.Option(False, "--allow-incomplete", help="Write the manifest of an incomplete "
                                          "set too, marked \"complete\": false with its problems (readers then "
                                          "refuse it unless told otherwise)."),
) -> None:
    """Write DIR/manifest.json listing the shards with recording/subject ids, status counts and
    each shard's pin (frame count, source frames, metadata digest) that readers check.

    An incomplete set (an unfinished ingest, a partial file, a live writer) is refused unless
    --allow-incomplete."""
    from glovelabel.manifest import write_manifest

    out = write_manifest(directory, sha256=sha256, allow_incomplete=allow_incomplete)
    typer.echo(f"wrote {out}")


def register(app: typer.Typer) -> None:
    for name, function in (("validate", validate), ("info", info), ("export", export), ("manifest", manifest)):
        command(app, name)(function)


def _print_table(summaries: list[dict], totals: dict) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    t = Table(title="glovelabel shards", caption="u/a/r/e: unreviewed/accepted/rejected/edited frames; "
              "bg/L/R: % of pixels background/left/right over all frames")
    # in a narrow terminal long names fold instead of squeezing the recording and subject
    # columns to one letter
    t.add_column("shard", overflow="fold", min_width=12)
    t.add_column("recording", overflow="fold", min_width=8)
    t.add_column("subject", overflow="fold", min_width=7)
    t.add_column("frames", justify="right", no_wrap=True)
    t.add_column("WxH", justify="right", no_wrap=True)
    t.add_column("u/a/r/e", justify="right", no_wrap=True)
    t.add_column("bg/L/R %", justify="right", no_wrap=True)

    def row(name, rec, subj, frames, size, st, fr, **kw):
        t.add_row(name, rec, subj, str(frames), size,
                  "/".join(str(st[k]) for k in ("unreviewed", "accepted", "rejected", "edited")),
                  "/".join(f"{100 * fr[k]:.1f}" for k in ("background", "left", "right")), **kw)

    for s in summaries:
        row(Path(s["path"]).name, s["recording_id"], s["subject_id"], s["n_frames"], f"{s['width']}x{s['height']}",
            s["status"], s["class_fractions"])
    if len(summaries) > 1:
        row("total", f"{len(totals['recordings'])} rec.", f"{len(totals['subjects'])} subj.", totals["frames"], "",
            totals["status"], totals["class_fractions"], style="bold")
    con = Console()
    if not con.is_terminal:  # piped or redirected: rich would assume 80 columns and fold every row
        con = Console(width=160)
    con.print(t)
    for s in summaries:
        k = s["intrinsics"]
        con.print(f"[bold]{escape(Path(s['path']).name)}[/]: source {escape(s['source_file'])} (sha256 {s['source_sha256'][:12]}…), "
                  f"frames {s['source_frame_range'][0]}..{s['source_frame_range'][1] - 1}, "
                  f"intrinsics fx={k['fx']:.2f} fy={k['fy']:.2f} cx={k['cx']:.2f} cy={k['cy']:.2f} px "
                  f"@ {k['width']}x{k['height']}, depth unit {s['depth_unit_m'] * 1000:g} mm, "
                  f"R_D {s['depth_range_m'][0]:g}-{s['depth_range_m'][1]:g} m, colour {s['color_format']}, "
                  f"tool {s['tool_version']}",
                  highlight=False, markup=True)
        cm = s["colour_model"]
        if cm:
            import json

            # The glove ranges are what a reader checks; provenance and the rest are in --json.
            brief = {k: cm[k] for k in ("left", "right") if k in cm} or cm
            con.print(f"  colour model: {json.dumps(brief, sort_keys=True)}", highlight=False, markup=False)
        _print_quality(con, s.get("quality"))


def _print_quality(con, q: dict | None) -> None:
    """The shard's quality summary (glovelabel.quality): per glove frames labelled, median
    pixels, depth rejection; then each finding naming its frames."""
    from rich.markup import escape

    if q is None:
        con.print("  quality: not recorded (shard written before quality signals, or by a tool)", highlight=False)
        return
    parts = [f"{side.upper()} {q[side]['frames_labelled']}/{q['frames']} frames labelled, median "
             f"{q[side]['median_px']:.0f} px, depth rejected {100 * q[side]['mean_depth_drop']:.0f}%"
             for side in ("left", "right")]
    con.print("  quality: " + "; ".join(parts), highlight=False)
    for line in q["findings"]:
        con.print(f"  [yellow]check:[/] {escape(line)}", highlight=False)
