"""``hpe-train fit`` on seg shards: every hand of every frame, one line per frame.

The labels of a shard (1 left, 2 right) give each hand's mask and its chirality; the PSO
estimator mirrors a right hand onto its left-hand model (thesis §4.1) and keeps one fit and
one scale per hand over a recording (it is reset when the shard's ``recording_id`` changes).
Output: ``OUT/joints.jsonl`` (:mod:`hpe_train.fit.output`).
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Iterable

from glovelabel.errors import ConfigError, InputError
from hpe_train.fit.estimator import FitConfig, PSOEstimator
from hpe_train.fit.output import JOINTS_NAME, frame_record, joints_writer
from hpe_train.fit.pso import PSOParams, thesis_schedule

#: Label value of each hand in a seg shard.
HAND_LABELS = (("left", 1), ("right", 2))
PRESETS = ("thesis", "refined")


def make_config(preset: str = "refined", *, iterations: int = 20, rigid_particles: int = 10,
                finger_particles: int = 15, all_iterations: int = 20, all_particles: int = 15,
                radius: float = 0.3, weights: dict | None = None, **overrides) -> FitConfig:
    """A :class:`FitConfig` from a preset (``thesis``: §4 as written; ``refined``: + extra
    terms, LM, re-initialisation), the schedule's budget, the PSO radius, term weights
    (``{"intersection": .., "smooth": .., "silhouette": ..}``, None = the preset's) and any
    other ``FitConfig`` field."""
    if preset not in PRESETS:
        raise ConfigError(f"--preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    if min(iterations, rigid_particles, finger_particles, all_particles) < 1 or all_iterations < 0:
        raise ConfigError("iterations and particles must be >= 1 (--all-iterations >= 0)")
    if not 0.0 < radius <= 1.0:
        raise ConfigError(f"--radius must be in (0, 1], got {radius}")
    base = FitConfig.thesis() if preset == "thesis" else FitConfig.refined()
    w = base.weights
    if weights:
        bad = {k: v for k, v in weights.items() if v is not None and v < 0}
        if bad:
            raise ConfigError(f"term weights must be >= 0, got {bad}")
        w = dataclasses.replace(w, **{k: v for k, v in weights.items() if v is not None})
    sched = thesis_schedule(iterations, rigid_particles, finger_particles, all_iterations, all_particles)
    kw = {k: v for k, v in overrides.items() if v is not None}
    return dataclasses.replace(base, schedule=sched, pso=PSOParams(radius=radius), weights=w, **kw)


def _progress(total: int, enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    return Progress(TextColumn("fit"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    disable=not enabled, transient=False)


def fit_shards(inputs: Iterable[str | Path], out_dir: str | Path, config: FitConfig | None = None, *,
               force: bool = False, progress: bool = True, log: Callable[[str], None] | None = None) -> dict:
    """Fit every hand of every frame of the shards named by ``inputs`` (files, folders,
    manifests: ``glovelabel.shards.find_shards``); write ``OUT/joints.jsonl``.

    Raises ``InputError`` (nothing written) when the output exists without ``force``, when
    the shards hold no frame, or when no hand of any frame could be fitted (the reasons
    counted). Returns a summary: frames, hands fitted, failures by reason, CPU ms per hand."""
    from glovelabel.shards import find_shards, open_shard

    out = Path(out_dir)
    if (out / JOINTS_NAME).exists() and not force:
        raise InputError(out / JOINTS_NAME, "exists (use --force to replace it)")
    shards = [open_shard(p) for p in find_shards(inputs)]
    total = sum(s.n_frames for s in shards)
    if total == 0:
        raise InputError(shards[0].path, "the shards hold no frame")
    est = PSOEstimator(config)
    stats = {"frames": total, "hands": 0, "failures": Counter(), "cpu_s": 0.0}
    with joints_writer(out) as write, _progress(total, progress) as bar:
        task = bar.add_task("fit", total=total)
        frame, recording = 0, None
        for shard in shards:
            if shard.meta.recording_id != recording:
                est.reset()
                recording = shard.meta.recording_id
            for i in range(shard.n_frames):
                write(_fit_frame(est, shard, i, frame, stats))
                frame += 1
                bar.advance(task)
        if stats["hands"] == 0:
            reasons = ", ".join(f"{k} x{v}" for k, v in stats["failures"].most_common()) or "no hand pixels"
            raise InputError(shards[0].path, f"no hand could be fitted in {total} frames ({reasons})")
    summary = {"out": str(out / JOINTS_NAME), "frames": total, "hands": stats["hands"],
               "failures": dict(stats["failures"]),
               "cpu_ms_per_hand": 1e3 * stats["cpu_s"] / max(stats["hands"], 1)}
    if log:
        log(f"wrote {summary['out']}: {total} frames, {stats['hands']} hands fitted, "
            f"{summary['cpu_ms_per_hand']:.0f} ms CPU per hand" + (f", failures {summary['failures']}"
                                                                    if summary["failures"] else ""))
    return summary


def _fit_frame(est: PSOEstimator, shard, i: int, frame: int, stats: dict) -> dict:
    labels, depth = shard.labels(i), shard.depth(i)
    intr = shard.meta.intrinsics
    if (intr.width, intr.height) != (depth.shape[1], depth.shape[0]):
        intr = None            # intrinsics of another resolution: the estimator reports it
    estimates = []
    for side, value in HAND_LABELS:
        mask = labels == value
        if not mask.any():
            continue           # this hand is not in the frame
        c0 = time.process_time()
        e = est.estimate(depth, mask, intr, side)
        stats["cpu_s"] += time.process_time() - c0
        if e.failure is None:
            stats["hands"] += 1
        else:
            stats["failures"][e.failure] += 1
        estimates.append(e)
    return frame_record(frame, f"{shard.path.name}#{i}", estimates)


__all__ = ["HAND_LABELS", "PRESETS", "fit_shards", "make_config"]


def is_shard_input(path: str | Path) -> bool:
    """True for a seg shard, a manifest or a folder holding shards; False for anything else
    (a recording, a depth PNG folder: the demo's inputs)."""
    p = Path(path)
    if p.is_dir():
        return (p / "manifest.json").is_file() or any(p.glob("*.h5"))
    return p.suffix == ".h5" or p.name == "manifest.json"
