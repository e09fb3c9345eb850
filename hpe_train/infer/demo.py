"""``hpe-train demo``: a recording (or shard, or depth PNG folder) in, joints and an overlay out.

Writes into ``out``: ``joints.jsonl`` (:mod:`hpe_train.infer.jsonl`), ``overlay.mp4`` (the
Figure 22 panels, :mod:`hpe_train.infer.overlay`), ``stills/frame-NNNNN.png`` (a few frames of
the overlay) and ``summary.json`` (frames, hands found, failures, per-stage ms per frame, the
models used with their sha256). The output files are written under temporary names and
renamed when complete; an ``out`` that already holds a demo is only replaced with ``force``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from glovelabel.errors import ConfigError, InputError

OUTPUTS = ("joints.jsonl", "overlay.mp4", "summary.json")
#: ``--estimator``: the pose network, or PSO fitting of the hand model (docs/fit.md).
ESTIMATORS = ("network", "pso")


@dataclass(frozen=True)
class DemoOptions:
    """Everything the demo command takes besides input and output (see ``hpe-train demo --help``)."""

    seg_model: str | None = None
    pose_model: str | None = None
    estimator: str = "network"
    fit_preset: str = "refined"
    fit_config: object = None  # a hpe_train.fit FitConfig for --estimator pso (None: fit_preset's)
    backend: str = "torch"
    smooth: bool = False
    depth_scale: float | None = None
    intrinsics: str | None = None
    max_frames: int = 0
    stills: int = 4
    threads: int = 0
    video: bool = True
    force: bool = False
    progress: bool = True


def check_out(out: Path, force: bool) -> None:
    """Refuse an ``out`` that holds a previous demo unless ``force``; create it."""
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    old = [n for n in OUTPUTS if (out / n).exists()]
    if old and not force:
        raise InputError(out, f"already holds a demo ({', '.join(old)}); pass --force to replace it")
    out.mkdir(parents=True, exist_ok=True)


def build_pipeline(opts: DemoOptions):
    """The pipeline and the model records for the summary (checkpoint errors: one line, exit 2)."""
    import torch

    from hpe_train.infer.pipeline import Pipeline
    from hpe_train.infer.pose import NetworkPoseEstimator
    from hpe_train.infer.seg import HandSegPredictor
    from hpe_train.infer.smooth import HandSmoother
    from hpe_train.infer.weights import default_model, sha256

    if opts.threads > 0:
        torch.set_num_threads(opts.threads)
    seg_path = Path(opts.seg_model) if opts.seg_model else default_model("seg")
    seg = HandSegPredictor(seg_path, backend=opts.backend, threads=opts.threads)
    models = {"seg": {"model": seg.name, "path": str(seg_path), "sha256": sha256(seg_path)}}
    if opts.estimator == "pso":
        pose, models["pose"] = _pso_estimator(opts)
    else:
        pose_path = Path(opts.pose_model) if opts.pose_model else default_model("pose")
        pose = NetworkPoseEstimator(pose_path, backend=opts.backend, threads=opts.threads)
        models["pose"] = {"model": pose.name, "path": str(pose_path), "sha256": sha256(pose_path)}
    return Pipeline(seg, pose, HandSmoother() if opts.smooth else None), models


def _pso_estimator(opts: DemoOptions):
    """The PSO model fitter (hpe_train.fit) with the ``fit_preset`` schedule, and its summary record."""
    from hpe_train.fit.estimator import PSOEstimator
    from hpe_train.fit.run import make_config

    if opts.pose_model:
        raise ConfigError("--pose-model does not apply to --estimator pso (it fits the hand model, no network)")
    cfg = opts.fit_config if opts.fit_config is not None else make_config(opts.fit_preset)
    return PSOEstimator(cfg), {"model": "pso", "preset": opts.fit_preset}


def check_options(opts: DemoOptions) -> None:
    """ConfigError for option values no run can use (before any output is made)."""
    if opts.estimator not in ESTIMATORS:
        raise ConfigError(f"--estimator must be one of {', '.join(ESTIMATORS)}, got {opts.estimator!r}")
    from hpe_train.fit.run import PRESETS

    if opts.fit_preset not in PRESETS:
        raise ConfigError(f"--fit-preset must be one of {', '.join(PRESETS)}, got {opts.fit_preset!r}")


def _still_frames(n: int | None, k: int) -> set[int]:
    if k <= 0:
        return set()
    if not n:
        return {30 * i for i in range(k)}
    return {round(i * (n - 1) / max(k - 1, 1)) for i in range(k)} if k > 1 else {0}


def _info(f, r, t_ms: dict) -> list[str]:
    lines = [f"frame {f.index}" + (f"  {f.source}" if f.source else "")]
    for h in r.hands:
        lines.append(f"{h.hand}: {h.pixels} px, score {h.score:.2f}")
    for h in r.failures:
        lines.append(f"{h.hand}: {h.failure}")
    if not r.hands and not r.failures:
        lines.append("no hand")
    lines.append(f"seg {t_ms['seg_ms']:.1f} ms  pose {t_ms['pose_ms']:.1f} ms")
    return lines


# long: the frame loop with its four outputs and the timings of each stage
def run_demo(input_path: str | Path, out: str | Path, opts: DemoOptions = DemoOptions()) -> dict:
    """Run the demo (see the module doc); returns the summary dict (also in summary.json)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from glovelabel.atomic import write_text
    from hpe_train.infer.inputs import open_input
    from hpe_train.infer.jsonl import JsonlWriter, frame_record
    from hpe_train.infer.overlay import OverlayWriter, compose, write_png
    from hpe_train.infer.pipeline import StageTimer

    out = Path(out)
    check_options(opts)
    check_out(out, opts.force)
    src = open_input(input_path, opts.depth_scale, opts.intrinsics)
    pipe, models = build_pipeline(opts)
    total = src.n_frames if not opts.max_frames else min(opts.max_frames, src.n_frames or opts.max_frames)
    stills_at, stills = _still_frames(total, opts.stills), []
    timer, counts, failures = StageTimer(), {"frames": 0, "with_hand": 0, "hands": 0}, {}
    video = OverlayWriter(out / "overlay.mp4", src.fps) if opts.video else None
    cols = (TextColumn("demo"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    try:
        with JsonlWriter(out / "joints.jsonl") as jl, Progress(*cols, disable=not opts.progress) as bar:
            task = bar.add_task("demo", total=total)
            it = iter(src.frames())
            for k in range(total if total else 1 << 62):
                t0 = time.perf_counter()
                f = next(it, None)
                if f is None:
                    break
                t1 = time.perf_counter()
                r = pipe.process(f.depth_m, src.intrinsics, f.timestamp)
                rec = frame_record(f.index, f.source, f.timestamp, r.hands, r.failures)
                jl.write(rec)
                t2 = time.perf_counter()
                if video is not None or k in stills_at:
                    img = compose(f.depth_m, r, f.color, _info(f, r, r.times_ms))
                    if video is not None:
                        video.write(img)
                    if k in stills_at:
                        name = out / "stills" / f"frame-{f.index:05d}.png"
                        write_png(name, img)
                        stills.append(str(name))
                t3 = time.perf_counter()
                timer.add({"read_ms": 1e3 * (t1 - t0), **r.times_ms, "overlay_ms": 1e3 * (t3 - t2)})
                counts["frames"] += 1
                counts["with_hand"] += int(bool(r.hands))
                counts["hands"] += len(r.hands)
                if rec["failure"]:
                    failures[rec["failure"]] = failures.get(rec["failure"], 0) + 1
                bar.advance(task)
    finally:
        if video is not None:
            video.close()
        src.close()
    summary = {"input": str(input_path), "input_kind": src.kind, "intrinsics": src.intrinsics.to_dict(),
               "has_color": src.has_color, "backend": opts.backend, "estimator": opts.estimator, "smooth": opts.smooth, "models": models,
               **counts, "failures": failures, "ms_per_frame": {k: round(v, 2) for k, v in timer.mean_ms().items()},
               "outputs": {"joints": str(out / "joints.jsonl"),
                           "overlay": str(out / "overlay.mp4") if video is not None and video.frames else None,
                           "stills": stills}}
    write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
