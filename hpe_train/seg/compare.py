"""The HandSeg variant study: one comparison over several trained and evaluated runs."""

from __future__ import annotations

from pathlib import Path

from glovelabel.errors import InputError
from hpe_train.seg.report import load_eval_report, write_comparison


def compare_runs(run_dirs: list[str | Path], out: str | Path, *, iters: int = 30, force: bool = False) -> list[dict]:
    """Collect each run's evaluation report (RUN/eval/report.json or RUN/report.json), profile its
    model (params, mult-adds at 1x240x320, CPU ms/frame at batch 1 with one thread, measured
    now, in this process, so the figures are comparable) and write the comparison to ``out``."""
    from hpe_train.profiling import profile_model

    if not run_dirs:
        raise InputError(None, "give at least one run directory to compare")
    rows = []
    for run in run_dirs:
        rep = load_eval_report(run)
        info = rep["info"]
        prof = profile_model(info["model"], batch=1, iters=iters, threads=1,
                             input_shape=(1, info["input_size"][1], info["input_size"][0]))
        rows.append({"run": str(run), "model": info["model"], "params": prof.params, "mult_adds": prof.mult_adds,
                     "ms_per_frame": prof.ms_per_sample, "frames": info["frames"], "recordings": info["recordings"],
                     "epoch": info["epoch"], "raw": rep["raw"], "postprocessed": rep["postprocessed"],
                     "component_vote": rep.get("component_vote")})
    rows.sort(key=lambda r: r["params"])
    write_comparison(rows, out, force=force)
    return rows
