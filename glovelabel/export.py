"""Export reviewed shard frames to image folders (``png``) or the public HandSeg layout.

``png``: ``DIR/depth/<rec>_<frame:06d>.png`` (uint16 millimetres, 0 invalid),
``DIR/labels/<same>.png`` (uint8 0 background / 1 left / 2 right), ``DIR/color/<same>.png``
(8-bit RGB) and ``DIR/index.csv`` (``name,recording,frame,status``); ``<frame>`` is the
source frame index.

``handseg``: the layout of the HandSeg dataset (Bojja, Malireddi et al. 2019):
``DIR/images/<name>.png`` (uint16 depth, millimetres) and ``DIR/masks/<name>.png`` (uint8) with
identical file names, and HandSeg's label convention 1 = right, 2 = left (swapped from ours).
Names are ``user-<subject>.<n:08d>.png``, ``n`` counting exported frames per subject; the
mapping back to recordings and frames is in ``DIR/index.csv``.

Nothing is written until the whole selection is known to be valid, and then everything is
written into a hidden staging folder beside the output (``.<name>.export-*``) and moved into
place only once complete, so a bad argument, a full disk or a kill never leaves a half-filled
output folder (a killed export leaves only the staging folder, which the next export of that
name removes). One export per output at a time (a lock file ``.<name>.lock`` beside it).
"""

from __future__ import annotations

import csv
import io
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from glovelabel.atomic import write_text
from glovelabel.errors import InputError, os_error_reason
from glovelabel.lockfile import OutputLock
from glovelabel.shards import Shard, Status

FORMATS = ("png", "handseg")
DEFAULT_STATUSES = (Status.ACCEPTED, Status.EDITED)
# Ours: 1 left, 2 right. HandSeg: 1 right, 2 left. The swap is its own inverse.
HANDSEG_LABEL_LUT = np.array([0, 2, 1], dtype=np.uint8)


@dataclass(frozen=True)
class ExportItem:
    """One frame to export: shard, frame index in the shard, and the output base name."""

    shard: Shard
    index: int
    name: str
    recording: str
    source_frame: int
    status: Status


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote: output folder, format, frames written and per-status counts."""

    out_dir: Path
    format: str
    n_frames: int
    status_counts: dict


def _safe(text: str) -> str:
    # File names must not contain separators or odd characters, whatever a recording id holds.
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text) or "_"


def _status_phrase(counts: dict[str, int]) -> str:
    nonzero = {k: v for k, v in counts.items() if v}
    total = sum(counts.values())
    if len(nonzero) == 1:
        (k, v), = nonzero.items()
        return f"all {v} {k}"
    return ", ".join(f"{v} {k}" for k, v in nonzero.items()) or f"{total} frames"


def select_frames(shards: Sequence[Shard], statuses: Sequence[Status], fmt: str = "png") -> list[ExportItem]:
    """Frames of ``shards`` whose status is in ``statuses``, with their output names.

    Raises :class:`InputError` when nothing matches (saying what the shards do hold) or when two
    frames would get the same name.
    """
    if fmt not in FORMATS:
        raise InputError(None, f"unknown export format {fmt!r} (choose from {', '.join(FORMATS)})")
    items: list[ExportItem] = []
    per_subject: dict[str, int] = {}
    seen: dict[str, Path] = {}
    for s in shards:
        st = s.status
        src = s.source_index
        for i in s.frames_with_status(statuses):
            rec = s.meta.recording_id
            if fmt == "png":
                name = f"{_safe(rec)}_{int(src[i]):06d}"
            else:
                subj = _safe(s.meta.subject_id)
                n = per_subject.get(subj, 0)
                per_subject[subj] = n + 1
                name = f"user-{subj}.{n:08d}"
            if name in seen:
                raise InputError(s.path, f"frame {int(src[i])} of recording {rec!r} is also in {seen[name]}; "
                                         "export each recording's frames once")
            seen[name] = s.path
            items.append(ExportItem(s, int(i), name, rec, int(src[i]), Status(int(st[i]))))
    if not items:
        wanted = ",".join(s.label for s in statuses)
        where = shards[0].path if len(shards) == 1 else f"{len(shards)} shards"
        counts = {s.label: 0 for s in Status}
        for sh in shards:
            for k, v in sh.status_counts().items():
                counts[k] += v
        others = [s.label for s in Status if counts[s.label] and s not in statuses]
        hint = f"; pass --status {','.join(others)} to include them" if others else ""
        raise InputError(None, f"no frames with status {wanted} in {where} ({_status_phrase(counts)}){hint}")
    return items


def check_out_dir(out_dir: Path, force: bool) -> None:
    """Refuse an existing non-empty ``out_dir`` unless ``force``; refuse a file in its place."""
    if out_dir.exists():
        if not out_dir.is_dir():
            raise InputError(out_dir, "exists and is not a directory")
        if any(out_dir.iterdir()) and not force:
            raise InputError(out_dir, "directory is not empty (pass --force to write into it)")


def _depth_mm(raw: np.ndarray, unit_m: float) -> np.ndarray:
    """uint16 depth in ``unit_m`` steps to uint16 millimetres (0 stays invalid)."""
    if abs(unit_m - 0.001) < 1e-12:
        return raw
    mm = np.rint(raw.astype(np.float64) * (unit_m / 0.001))
    mm[(raw == 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def _png(img: np.ndarray) -> bytes:
    import cv2

    # zlib level 1 with a fixed PNG row filter: adaptive filtering costs 2-4x the CPU for no
    # gain on depth/labels (filter NONE is smallest there) and ~5 % on colour (SUB).
    flt = cv2.IMWRITE_PNG_FILTER_SUB if img.ndim == 3 else cv2.IMWRITE_PNG_FILTER_NONE
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, flt])
    if not ok:
        raise InputError(None, "PNG encoding failed")
    return buf.tobytes()


def _write_png(path: Path, img: np.ndarray) -> None:
    """Encode and write atomically (temp name + rename); durability comes from one final sync."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_bytes(_png(img))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def export_frames(items: Sequence[ExportItem], out_dir: str | os.PathLike, fmt: str = "png", *,
                  force: bool = False, progress: bool = True, workers: int = 2) -> ExportResult:
    """Write ``items`` (from :func:`select_frames`) to ``out_dir`` in format ``fmt``.

    Frames are read here (h5py) and encoded and written by ``workers`` threads (OpenCV and
    file writes release the GIL) into a staging folder that is moved into place when complete
    (see the module docstring); an OS error (full disk, permissions) becomes an InputError
    naming the output, which is left as it was.
    """
    out = Path(out_dir)
    check_out_dir(out, force)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(out.parent, f"cannot create the output's folder ({os_error_reason(e)})") from None
    with OutputLock(out.parent / f".{out.name}.lock", f"export to {out.name}"):
        for old in out.parent.glob(f".{out.name}.export-*"):
            shutil.rmtree(old, ignore_errors=True)  # a killed export's staging folder (we hold the lock)
        try:
            stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.export-", dir=out.parent))
        except OSError as e:
            raise InputError(out.parent, f"cannot write here ({os_error_reason(e)})") from None
        try:
            result = _export_into(items, stage, fmt, progress, workers)
            _move_into_place(stage, out)
        except OSError as e:
            raise InputError(out, f"export failed ({os_error_reason(e)}); nothing was written to it") from None
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    return ExportResult(out, result.format, result.n_frames, result.status_counts)


def _move_into_place(stage: Path, out: Path) -> None:
    """The finished staging folder becomes ``out``: renamed when ``out`` is new or empty, else
    (``--force`` into a filled folder) file by file, each with one rename."""
    if out.is_dir() and not any(out.iterdir()):
        out.rmdir()
    if not out.exists():
        os.rename(stage, out)
        return
    for src in sorted(q for q in stage.rglob("*") if q.is_file()):
        dst = out / src.relative_to(stage)
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)


def _export_into(items: Sequence[ExportItem], out: Path, fmt: str, progress: bool, workers: int) -> ExportResult:
    """Write every file of the export into the (new, empty) folder ``out``."""
    from concurrent.futures import ThreadPoolExecutor

    import cv2

    if fmt == "png":
        sub = {"depth": out / "depth", "labels": out / "labels", "color": out / "color"}
    else:
        sub = {"depth": out / "images", "labels": out / "masks"}
    for d in sub.values():
        d.mkdir(parents=True, exist_ok=True)
    rows = []
    counts = {s.label: 0 for s in Status}
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    def job(it: ExportItem, depth: np.ndarray, labels: np.ndarray, color: np.ndarray | None) -> None:
        _write_png(sub["depth"] / f"{it.name}.png", depth)
        _write_png(sub["labels"] / f"{it.name}.png", labels)
        if color is not None:
            _write_png(sub["color"] / f"{it.name}.png", cv2.cvtColor(color, cv2.COLOR_RGB2BGR))

    cols = (TextColumn("export"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*cols, console=Console(stderr=True), disable=not progress, transient=True) as bar, \
            ThreadPoolExecutor(max(1, workers), thread_name_prefix="export") as pool:
        task = bar.add_task("export", total=len(items))
        pending = []
        for it in items:
            s = it.shard
            depth = _depth_mm(s.depth_raw(it.index), s.depth_unit_m)
            labels = s.labels(it.index)
            if fmt == "handseg":
                labels = HANDSEG_LABEL_LUT[labels]
            color = s.color(it.index) if fmt == "png" and s.has_color else None
            pending.append(pool.submit(job, it, depth, labels, color))
            rows.append((it.name, it.recording, it.source_frame, it.status.label))
            counts[it.status.label] += 1
            # Bounded look-ahead keeps memory flat and surfaces a write error promptly.
            while len(pending) > 4 * workers:
                pending.pop(0).result()
                bar.advance(task)
        for f in pending:
            f.result()
            bar.advance(task)
    if hasattr(os, "sync"):
        os.sync()  # one flush for all images instead of an fsync per file
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "recording", "frame", "status"])
    w.writerows(rows)
    write_text(out / "index.csv", buf.getvalue())
    return ExportResult(out, fmt, len(items), counts)


def export_shards(shards: Sequence[Shard], out_dir: str | os.PathLike, fmt: str = "png",
                  statuses: Sequence[Status] = DEFAULT_STATUSES, *, force: bool = False,
                  progress: bool = True) -> ExportResult:
    """Select frames by status and export them; see the module docstring for the layouts."""
    check_out_dir(Path(out_dir), force)
    items = select_frames(shards, statuses, fmt)
    return export_frames(items, out_dir, fmt, force=force, progress=progress)
