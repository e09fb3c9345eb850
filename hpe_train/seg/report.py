"""Segmentation reports: Markdown + JSON + PNG (matplotlib, Agg backend).

* :func:`write_eval_report` - one evaluation: per-class precision / recall / F1 with and without
  post-processing (``report.md``, ``report.json``, ``scores.png``, ``samples.png``).
* :func:`write_comparison` - the variant study of thesis Table 1 / Figures 5-7: P / R / F1 per
  hand, params, mult-adds and ms/frame per run (``comparison.md``, ``comparison.json``,
  ``precision.png``, ``recall.png``, ``f1.png``).
* :func:`write_training_report` - training curves of one run (``training.md``, ``training.png``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from glovelabel.atomic import atomic_path, write_json, write_text
from glovelabel.errors import InputError, TrainingError
from hpe_train import __version__
from hpe_train.seg.metrics import CLASS_NAMES, SegScores

# Label colours for pictures: background dark grey, left hand blue, right hand orange.
LABEL_RGB = np.array([[40, 40, 40], [31, 119, 180], [255, 127, 14]], dtype=np.uint8)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_fig(fig, path: Path) -> None:
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=100, bbox_inches="tight")
    _plt().close(fig)


def check_out_dir(out: str | Path, marker: str, force: bool) -> Path:
    """Create ``out``; refuse (InputError) when ``out/marker`` exists and not ``force``."""
    out = Path(out)
    if (out / marker).exists() and not force:
        raise InputError(out, f"already holds {marker}; pass --force to overwrite it")
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _scores_table(raw: SegScores, post: SegScores, vote: SegScores | None = None) -> list[str]:
    sets = [("", raw), (" (largest)", post)] + ([(" (vote)", vote)] if vote is not None else [])
    head = "| class | " + " | ".join(f"precision{t} | recall{t} | F1{t}" for t, _ in sets) + " | GT pixels |"
    rows = [head, "|---|" + "---:|" * (3 * len(sets) + 1)]
    for i, a in enumerate(raw.classes):
        cells = " | ".join(f"{s.classes[i].precision:.4f} | {s.classes[i].recall:.4f} | {s.classes[i].f1:.4f}"
                           for _, s in sets)
        rows.append(f"| {a.name} | {cells} | {a.support:,} |")
    rows.append("| **macro hand F1** | " + " | ".join(f" | | **{s.hand_f1:.4f}**" for _, s in sets) + " | |")
    return rows


def _confusion_md(s: SegScores) -> list[str]:
    rows = ["| truth \\ predicted | " + " | ".join(CLASS_NAMES) + " |", "|---|" + "---:|" * len(CLASS_NAMES)]
    for name, row in zip(CLASS_NAMES, s.confusion, strict=True):
        rows.append(f"| {name} | " + " | ".join(f"{v:,}" for v in row) + " |")
    return rows


def plot_scores(raw: SegScores, post: SegScores, path: Path, title: str, vote: SegScores | None = None) -> None:
    """Grouped bars: precision, recall, F1 per class, raw, largest component and component vote."""
    plt = _plt()
    sets = [("raw argmax", raw), ("largest component", post)] + ([("component vote", vote)] if vote else [])
    width = 0.8 / len(sets)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    x = np.arange(len(CLASS_NAMES))
    for ax, metric in zip(axes, ("precision", "recall", "f1"), strict=True):
        for k, (label, sc) in enumerate(sets):
            off = (k - (len(sets) - 1) / 2) * width
            vals = [getattr(c, metric) for c in sc.classes]
            ax.bar(x + off, vals, width, label=label)
            for xi, v in enumerate(vals):
                ax.text(xi + off, v + 0.01, f"{v:.3f}", ha="center", fontsize=6)
        ax.set_xticks(x, CLASS_NAMES)
        ax.set_title(metric if metric != "f1" else "F1")
        ax.set_ylim(0, 1.08)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(sets), fontsize=8, bbox_to_anchor=(0.5, -0.06))
    fig.suptitle(title, y=1.02)
    _save_fig(fig, path)


def colorize(labels: np.ndarray) -> np.ndarray:
    """HxW labels (0/1/2) to an HxWx3 uint8 picture (background grey, left blue, right orange)."""
    return LABEL_RGB[np.clip(labels, 0, 2)]


def plot_samples(samples, path: Path) -> None:
    """Grid, one row per frame: depth input, ground truth, prediction, largest component, vote."""
    plt = _plt()
    n = len(samples.names)
    fig, axes = plt.subplots(n, 5, figsize=(15, 2.4 * n), squeeze=False)
    for i in range(n):
        d = np.where(samples.depth[i] < 0, np.nan, samples.depth[i])
        panels = [(d, "depth (eq. 1)"), (colorize(samples.truth[i]), "ground truth"),
                  (colorize(samples.pred[i]), "prediction"), (colorize(samples.post[i]), "largest component"),
                  (colorize(samples.vote[i]), "component vote")]
        for j, (img, title) in enumerate(panels):
            ax = axes[i, j]
            ax.imshow(img, cmap="viridis_r" if j == 0 else None, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(title, fontsize=9)
            if j == 0:
                ax.set_ylabel(samples.names[i], fontsize=7)
    fig.suptitle("blue = left hand, orange = right hand", fontsize=9)
    _save_fig(fig, path)


def write_eval_report(result, out: str | Path, force: bool = False) -> Path:
    """Write report.json, report.md, scores.png, samples.png for an EvalResult into ``out``."""
    out = check_out_dir(out, "report.json", force)
    info = result.info
    data = {"kind": "hpe_train.seg.eval", "tool_version": __version__, "info": info,
            "raw": result.raw.to_dict(), "postprocessed": result.post.to_dict(),
            "component_vote": result.vote.to_dict()}
    plot_scores(result.raw, result.post, out / "scores.png", f"{info['model']} on {info['frames']} frames",
                vote=result.vote)
    if len(result.samples.names):
        plot_samples(result.samples, out / "samples.png")
    md = [f"# HandSeg evaluation: {info['model']}", "",
          f"- checkpoint: `{info['checkpoint']}` (epoch {info['epoch']})",
          f"- test data: {info['frames']} frames from {info['shards']} shard(s), recordings "
          f"{', '.join(info['recordings'])}",
          f"- input {info['input_size'][0]}x{info['input_size'][1]} px; one global confusion matrix over all "
          f"{result.raw.pixels:,} test pixels",
          "- post-processing: keep the largest 8-connected component per hand class"
          + (f" after a {info['postprocess']['median_ksize']}px median blur" if info["postprocess"]["median_ksize"]
             else "") + " (thesis; columns \"largest\")",
          "- component vote (beyond the thesis; columns \"vote\"): each 8-connected foreground component takes "
          "the hand with the larger summed softmax probability (components where the minority hand covers >= "
          f"{info['postprocess']['component_vote']['split_fraction']:.2f} keep per-pixel labels as two touching "
          "hands), then the largest component per hand",
          "- prediction: mean softmax of the frame and its mirror image (--tta-flip)"
          if info["postprocess"].get("tta_flip") else "- prediction: softmax of the frame (no test-time augmentation)",
          f"- network time {info['net_ms_per_frame']:.2f} ms/frame on {info['device']} (batch {info['batch_size']})",
          f"- tool version {__version__}"]
    if info["overlap_with_training"]:
        md.append(f"- **warning**: recordings {', '.join(info['overlap_with_training'])} were also used for "
                  "training; these scores are not held-out scores")
    md += ["", "## Scores", "", *_scores_table(result.raw, result.post, result.vote), "",
           "## Confusion matrix (raw argmax, pixels)", "", *_confusion_md(result.raw), "",
           "![scores](scores.png)", ""]
    if len(result.samples.names):
        md += ["## Sample frames", "", "![samples](samples.png)", ""]
    write_json(out / "report.json", data)
    write_text(out / "report.md", "\n".join(md))
    return out


def _check_seg_run(run: Path) -> None:
    """TrainingError when the run's config names a model of the other task (a pose run's
    metrics have no F1 columns: the report would fail half-way with a KeyError)."""
    import hpe_train.models  # noqa: F401  (fills the registry)
    from hpe_train.checkpoint import TASK_NAMES
    from hpe_train.models.registry import get_entry

    try:
        model = json.loads((run / "config.json").read_text()).get("model")
        task = get_entry(model).task if model else "seg"
    except Exception:  # no or unreadable config, unknown model: the report shows what it has
        return
    if task != "seg":
        raise TrainingError(f"{run}: a {TASK_NAMES.get(task, task)} run (model {model}), not a `seg train` run; "
                            "its report is `hpe-train pose report`")


def load_eval_report(path: str | Path) -> dict:
    """A report.json written by :func:`write_eval_report` (``path`` = the file or its folder)."""
    p = Path(path)
    if p.is_dir():
        cands = [p / "report.json", p / "eval" / "report.json"]
        p = next((c for c in cands if c.is_file()), cands[0])
    if not p.is_file():
        raise InputError(path, "no evaluation report (report.json or eval/report.json); run "
                               "`hpe-train seg eval --checkpoint RUN/best.pt --data TEST_SHARDS --out RUN/eval` first")
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise InputError(p, f"not valid JSON ({e.msg} at line {e.lineno})") from None
    if d.get("kind") != "hpe_train.seg.eval":
        raise InputError(p, "not a HandSeg evaluation report (kind != hpe_train.seg.eval)")
    return d


def write_comparison(rows: list[dict], out: str | Path, force: bool = False) -> Path:
    """The variant study: ``rows`` are dicts with model, params, mult_adds, ms_per_frame and the
    raw / postprocessed score dicts of an evaluation. Writes comparison.{md,json} and
    precision.png, recall.png, f1.png (thesis Figures 5-7)."""
    out = check_out_dir(out, "comparison.json", force)
    plt = _plt()
    names = [r["model"] for r in rows]
    for metric, title in (("precision", "Precision"), ("recall", "Recall"), ("f1", "F1 score")):
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
        for ax, hand in zip(axes, ("left", "right"), strict=True):
            raw = [r["raw"]["classes"][hand][metric] for r in rows]
            post = [r["postprocessed"]["classes"][hand][metric] for r in rows]
            x = np.arange(len(rows))
            ax.bar(x - 0.2, raw, 0.4, label="raw argmax")
            ax.bar(x + 0.2, post, 0.4, label="largest component")
            for xi, (a, b) in enumerate(zip(raw, post, strict=True)):
                ax.text(xi - 0.2, a + 0.01, f"{a:.3f}", ha="center", fontsize=7)
                ax.text(xi + 0.2, b + 0.01, f"{b:.3f}", ha="center", fontsize=7)
            ax.set_xticks(x, names, fontsize=8)
            ax.set_title(f"{hand} hand")
            ax.set_ylim(0, 1.08)
            ax.grid(axis="y", alpha=0.3)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, bbox_to_anchor=(0.5, -0.06))
        fig.suptitle(f"{title} of left & right hand segmentation", y=1.02)
        _save_fig(fig, out / f"{metric}.png")
    md = ["# HandSeg variant comparison (thesis Table 1, Figures 5-7)", "",
          "Scores: one global confusion matrix per run over its held-out test frames; raw argmax "
          "(the thesis's Table 1 is without post-processing) and, in brackets, with the largest component "
          "kept per hand. ms/frame: batch 1, 1 CPU thread, 1x240x320, median of timed runs on this machine.", "",
          "| model | params | mult-adds | ms/frame | P left | R left | F1 left | P right | R right | F1 right "
          "| test frames |",
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        cells = []
        for hand in ("left", "right"):
            for m in ("precision", "recall", "f1"):
                cells.append(f"{r['raw']['classes'][hand][m]:.4f} ({r['postprocessed']['classes'][hand][m]:.4f})")
        md.append(f"| {r['model']} | {r['params']:,} | {r['mult_adds'] / 1e6:.2f} M | {r['ms_per_frame']:.2f} | "
                  + " | ".join(cells) + f" | {r['frames']:,} |")
    voted = [r for r in rows if r.get("component_vote")]
    if voted:  # reports written before the component vote existed have none
        md += ["", "With the component vote (beyond the thesis; see report.md of each run):", "",
               "| model | P left | R left | F1 left | P right | R right | F1 right |", "|---|" + "---:|" * 6]
        for r in voted:
            c = r["component_vote"]["classes"]
            md.append(f"| {r['model']} | " + " | ".join(f"{c[h][m]:.4f}" for h in ("left", "right")
                                                         for m in ("precision", "recall", "f1")) + " |")
    md += ["", "![precision](precision.png)", "", "![recall](recall.png)", "", "![f1](f1.png)", ""]
    write_json(out / "comparison.json", {"kind": "hpe_train.seg.compare", "tool_version": __version__, "runs": rows})
    write_text(out / "comparison.md", "\n".join(md))
    return out


def write_training_report(run_dir: str | Path, out: str | Path, force: bool = False) -> Path:
    """Training curves (train loss, validation hand F1 per epoch) of a run directory."""
    from hpe_train.engine import MetricLogger

    run = Path(run_dir)
    rows = MetricLogger.read(run)
    if not rows:
        raise TrainingError(f"{run}: no metrics.jsonl (is this a `hpe-train seg train` run directory?)")
    _check_seg_run(run)
    out = check_out_dir(out, "training.md", force)
    train = [r for r in rows if r["split"] == "train"]
    val = [r for r in rows if r["split"] == "val"]
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
    ax[0].plot([r["step"] for r in train], [r["loss"] for r in train], marker=".")
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("train cross-entropy")
    ax[0].grid(alpha=0.3)
    for key, lab in (("left_f1", "left"), ("right_f1", "right"), ("hand_f1", "macro hands")):
        if val:
            ax[1].plot([r["step"] for r in val], [r[key] for r in val], marker=".", label=lab)
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("validation F1 (raw)")
    ax[1].set_ylim(0, 1)
    ax[1].grid(alpha=0.3)
    if val:
        ax[1].legend(fontsize=8)
    _save_fig(fig, out / "training.png")
    cfg = json.loads((run / "config.json").read_text()) if (run / "config.json").exists() else {}
    summ = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
    md = [f"# Training run `{run}`", "", f"- model {cfg.get('model', '?')}, epochs {len(train)}, batch "
          f"{cfg.get('batch_size', '?')}, lr {cfg.get('lr', '?')}, betas {cfg.get('betas', '?')}, seed {cfg.get('seed', '?')}",
          f"- train frames {cfg.get('train_data', {}).get('frames', '?')}, validation "
          f"{(cfg.get('val_data') or {}).get('frames', 0)} frames from {(cfg.get('val_data') or {}).get('recordings', [])}"]
    if summ:
        md.append(f"- wall time {summ['wall_s']:.0f} s on {summ['device']} x{summ['world_size']}; best epoch "
                  f"{summ['best']['epoch']} ({summ['best']['criterion']} {summ['best']['score']:.4f})")
    md += ["", "| epoch | train loss | samples/s | val F1 left | val F1 right | val hand F1 |",
           "|---:|---:|---:|---:|---:|---:|"]
    vb = {r["step"]: r for r in val}
    for r in train:
        v = vb.get(r["step"], {})
        cells = " | ".join(f"{v[k]:.4f}" if k in v else "" for k in ("left_f1", "right_f1", "hand_f1"))
        md.append(f"| {r['step']} | {r['loss']:.4f} | {r['samples_per_s']:.1f} | {cells} |")
    md += ["", "![training curves](training.png)", ""]
    write_text(out / "training.md", "\n".join(md))
    return out
