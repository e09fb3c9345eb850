"""Pose report (Markdown + JSON + PNG) of a training run or a leave-one-subject-out run.

Figures follow the thesis: per-subject error (Table 3's averaging), per-joint error (Figure 20),
fraction of frames whose worst joint is within 0-80 mm (Figure 21) and the training curves
(Figure 19); the mean-pose baseline is always drawn beside the network.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from glovelabel import __version__
from glovelabel.errors import InputError
from hpe_train.pose.evaluate import THRESHOLDS_MM, frames_within
from hpe_train.pose.msra import JOINT_NAMES
from hpe_train.pose.train import DONE


def find_runs(run: Path) -> list[Path]:
    """Finished run folders: ``run`` itself, or its ``fold-*`` folds (in subject order)."""
    run = Path(run)
    if not run.is_dir():
        raise InputError(run, "not a run folder")
    if (run / DONE).exists():
        return [run]
    folds = sorted(run.glob("fold-*"), key=lambda p: (len(p.name), p.name))
    if not folds:
        raise InputError(run, "no finished run here (no done.json and no fold-* folders)")
    unfinished = [f.name for f in folds if not (f / DONE).exists()]
    if unfinished:
        raise InputError(run, f"unfinished fold(s) {', '.join(unfinished)}; resume the run first")
    return folds


def _neurons(entry) -> int | None:
    for k in ("neurons", "n_neurons", "fc_width", "fc", "width", "n"):
        if isinstance(entry.kwargs.get(k), int):
            return entry.kwargs[k]
    m = re.search(r"-(\d+)$", entry.name)
    return int(m.group(1)) if m else None


def model_row(name: str) -> dict:
    """Table 3 columns from the registry: neurons, params, mult-adds (M at 1x96x96), size (MiB)."""
    try:
        from hpe_train.models.registry import create_model, get_entry
        from hpe_train.profiling import count_mult_adds, count_params

        entry = get_entry(name)
        model = create_model(name)
        size = sum(t.numel() * t.element_size() for t in model.state_dict().values()) / 2**20
        return {"model": name, "neurons": _neurons(entry), "params": count_params(model),
                "mult_adds_m": count_mult_adds(model, tuple(entry.input_shape)) / 1e6, "size_mib": size}
    except Exception as e:  # an unknown / unbuildable model must not stop the report
        return {"model": name, "neurons": None, "params": None, "mult_adds_m": None, "size_mib": None,
                "profile_error": str(e)}


def collect(run: Path) -> dict:
    """Everything the report shows, as plain data (also written as report.json)."""
    runs = find_runs(run)  # before importing torch (via the engine): bad input fails fast
    from hpe_train.engine import MetricLogger

    per_subject, net_err, base_err, curves, models = {}, [], [], {}, set()
    for r in runs:
        ev = json.loads((r / "eval.json").read_text())
        models.add(ev["model"])
        with np.load(r / "eval.npz") as z:
            net_err.append(z["net_err_mm"])
            base_err.append(z["base_err_mm"])
        for s, v in ev["per_subject"].items():
            per_subject[s] = v
        rows = MetricLogger.read(r)
        curves[",".join(ev["test_subjects"])] = {
            "epoch": [x["step"] for x in rows if x["split"] == "test"],
            "test_error_mm": [x["mean_error_mm"] for x in rows if x["split"] == "test"],
            "train_loss": [x["loss"] for x in rows if x["split"] == "train"],
            "epoch_s": [x["epoch_s"] for x in rows if x["split"] == "train"],
        }
    cfg = json.loads((runs[0] / "config.json").read_text()) if (runs[0] / "config.json").exists() else {}
    ne, be = np.concatenate(net_err), np.concatenate(base_err)
    net_avg = float(np.mean([v["network_mm"] for v in per_subject.values()]))
    base_avg = float(np.mean([v["baseline_mm"] for v in per_subject.values()]))
    model = sorted(models)[0] if len(models) == 1 else ",".join(sorted(models))
    row = model_row(model)
    return {
        "schema": "hpe_train.pose_report", "schema_version": 1, "tool_version": __version__,
        "run": str(run), "model": model, "folds": len(runs),
        "config": {k: cfg.get(k) for k in ("data", "epochs", "batch_size", "lr", "weight_decay", "lr_decay",
                                           "heatmap_weight", "cube_mm", "augment", "max_train_frames", "seed")},
        "train_seconds": {s: float(np.sum(v["epoch_s"])) for s, v in curves.items()},
        "per_subject": per_subject,
        "average": {"network_mm": net_avg, "baseline_mm": base_avg, "ratio": net_avg / base_avg},
        "per_joint": {"names": list(JOINT_NAMES), "network_mm": ne.mean(0).tolist(),
                      "network_std_mm": ne.std(0).tolist(), "baseline_mm": be.mean(0).tolist(),
                      "baseline_std_mm": be.std(0).tolist()},
        "frames_within": {"thresholds_mm": THRESHOLDS_MM.tolist(), "network": frames_within(ne).tolist(),
                          "baseline": frames_within(be).tolist()},
        "table": [{**row, "error_mm": net_avg},
                  {"model": "mean pose (baseline)", "neurons": None, "params": 63, "mult_adds_m": 0.0,
                   "size_mib": 63 * 8 / 2**20, "error_mm": base_avg}],
        "curves": curves,
    }


def _plots(d: dict, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    subs = list(d["per_subject"])
    fig, ax = plt.subplots(figsize=(max(4, 1 + 0.8 * len(subs)), 3.2))
    x = np.arange(len(subs))
    ax.bar(x - 0.2, [d["per_subject"][s]["network_mm"] for s in subs], 0.4, label=d["model"])
    ax.bar(x + 0.2, [d["per_subject"][s]["baseline_mm"] for s in subs], 0.4, label="mean pose", color="0.6")
    ax.set_xticks(x, subs)
    ax.set_ylabel("mean joint error (mm)")
    ax.set_title("Leave-one-subject-out: error per held-out subject")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "per_subject.png", dpi=100)
    names.append("per_subject.png")
    plt.close(fig)

    pj = d["per_joint"]
    fig, ax = plt.subplots(figsize=(9, 3.6))
    x = np.arange(len(pj["names"]))
    ax.bar(x - 0.2, pj["network_mm"], 0.4, yerr=pj["network_std_mm"], capsize=2, label=d["model"])
    ax.bar(x + 0.2, pj["baseline_mm"], 0.4, yerr=pj["baseline_std_mm"], capsize=2, label="mean pose", color="0.6")
    ax.set_xticks(x, pj["names"], rotation=70, fontsize=7)
    ax.set_ylabel("mean error (mm), bars: std")
    ax.set_title("Per-joint error (cf. thesis Figure 20)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "per_joint.png", dpi=100)
    names.append("per_joint.png")
    plt.close(fig)

    fw = d["frames_within"]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.plot(fw["thresholds_mm"], 100 * np.asarray(fw["network"]), label=d["model"])
    ax.plot(fw["thresholds_mm"], 100 * np.asarray(fw["baseline"]), label="mean pose", color="0.5")
    ax.set_xlabel("threshold: worst joint error (mm)")
    ax.set_ylabel("frames within threshold (%)")
    ax.set_xlim(0, 80)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.set_title("Frames within threshold (cf. Figure 21)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "frames_within.png", dpi=100)
    names.append("frames_within.png")
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
    for s, c in d["curves"].items():
        a1.plot(c["epoch"], c["test_error_mm"], marker=".", label=f"test {s}")
        a2.plot(c["epoch"][:len(c["train_loss"])], c["train_loss"], marker=".", label=f"fold {s}")
    a1.axhline(d["average"]["baseline_mm"], color="0.5", ls="--", label="mean pose (avg)")
    a1.set_xlabel("epoch")
    a1.set_ylabel("test mean joint error (mm)")
    a1.set_title("Test error per epoch (cf. Figure 19)")
    a1.legend(fontsize=7)
    a2.set_xlabel("epoch")
    a2.set_ylabel("training loss")
    a2.set_yscale("log")
    a2.set_title("Training loss")
    a2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=100)
    names.append("curves.png")
    plt.close(fig)
    return names


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def write_report(run: str | Path, out: str | Path) -> Path:
    """Write ``report.md``, ``report.json`` and the PNG figures into ``out``; returns report.md."""
    from glovelabel.atomic import write_json, write_text

    run, out = Path(run), Path(out)
    d = collect(run)
    out.mkdir(parents=True, exist_ok=True)
    pngs = _plots(d, out)
    write_json(out / "report.json", d)
    a = d["average"]
    lines = [f"# Pose report: {d['model']}", "",
             f"Run `{run}` ({d['folds']} fold(s)); hpe_train {__version__}. Errors are mean Euclidean joint "
             f"errors in mm over 21 joints and all test frames; the average is the mean of the per-subject "
             f"errors (as in the thesis' Table 3). Baseline: the mean normalised training pose placed in "
             f"each test crop's 175 mm cube.", "",
             f"**Average: network {a['network_mm']:.2f} mm, mean-pose baseline {a['baseline_mm']:.2f} mm "
             f"(ratio {a['ratio']:.2f}).**", "",
             "Training: " + ", ".join(f"{k} {v}" for k, v in d["config"].items() if v is not None)
             + "; training time per fold: " + ", ".join(f"{s} {t / 60:.1f} min" for s, t in d["train_seconds"].items())
             + ".", "",
             "| held-out subject | frames | network (mm) | mean pose (mm) |", "|---|---:|---:|---:|"]
    for s, v in d["per_subject"].items():
        lines.append(f"| {s} | {v['frames']} | {v['network_mm']:.2f} | {v['baseline_mm']:.2f} |")
    lines.append(f"| **average** | | **{a['network_mm']:.2f}** | **{a['baseline_mm']:.2f}** |")
    lines += ["", "## Table 3 style", "", "| model | neurons | error (mm) | params | mult-adds (M) | size (MiB) |",
              "|---|---:|---:|---:|---:|---:|"]
    for r in d["table"]:
        lines.append(f"| {r['model']} | {_fmt(r['neurons'], 'd')} | {r['error_mm']:.3f} | {_fmt(r['params'], ',')} | "
                     f"{_fmt(r['mult_adds_m'], '.3f')} | {_fmt(r['size_mib'], '.3f')} |")
    fw = d["frames_within"]
    w = {t: (n, b) for t, n, b in zip(fw["thresholds_mm"], fw["network"], fw["baseline"], strict=True)}
    lines += ["", "## Frames whose worst joint is within a threshold", "",
              "| threshold (mm) | network | mean pose |", "|---:|---:|---:|"]
    for t in (10.0, 20.0, 30.0, 40.0, 50.0, 80.0):
        lines.append(f"| {t:.0f} | {100 * w[t][0]:.1f} % | {100 * w[t][1]:.1f} % |")
    lines += ["", "## Figures", ""] + [f"![{p}]({p})" for p in pngs] + [""]
    md = out / "report.md"
    write_text(md, "\n".join(lines))
    return md
