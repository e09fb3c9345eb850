"""``hpe-train seg ...``: HandSeg training, evaluation, reports, variant comparison, export."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from glovelabel.cliutil import command

seg_app = typer.Typer(help="HandSeg hand segmentation: train, eval, report, compare, export.", no_args_is_help=True)

QUIET = typer.Option(False, "--quiet", help="No progress bar.")
ALLOW_INCOMPLETE = typer.Option(False, "--allow-incomplete", help="Use a shard set that is not complete (an "
                                "unfinished or killed ingest, a partial file, a stale run record or manifest) "
                                "instead of refusing it; a warning names what is missing.")


def _run_dir_lock(out: Path, purpose: str):
    """The lock of a run folder (one writer per run: a second ``seg train --out`` of it is
    refused, naming the first); held by the main process only (torchrun's other ranks write
    nothing there), elsewhere a no-op."""
    import contextlib
    import os

    from glovelabel.errors import InputError, os_error_reason
    from glovelabel.lockfile import OutputLock

    if int(os.environ.get("RANK", "0")) != 0:
        return contextlib.nullcontext()
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        # mkdir(parents=True) says "exists" of a part of the path that is a file
        why = "a part of the path is not a directory" if isinstance(e, FileExistsError) else os_error_reason(e)
        raise InputError(out, f"cannot create the run folder ({why})") from None
    return OutputLock(out.parent / f".{out.name}.lock", purpose)


def _parse_wh(text: str, option: str, example: str) -> tuple[int, int]:
    """``WxH`` (pixels, both positive) from an option's text; a ConfigError names the option."""
    from glovelabel.errors import ConfigError

    try:
        wh = tuple(int(v) for v in text.lower().split("x"))
    except ValueError:
        wh = ()
    if len(wh) != 2 or min(wh) <= 0:
        raise ConfigError(f"{option} must look like {example}, got {text!r}")
    return wh


def _parse_translate_x(text: str) -> tuple[float, float]:
    """``MIN,MAX`` with -1 < MIN <= MAX < 1 (fractions of the width)."""
    from glovelabel.errors import ConfigError

    try:
        tx = tuple(float(v) for v in text.split(","))
    except ValueError:
        tx = ()
    if not (len(tx) == 2 and -1 < tx[0] <= tx[1] < 1):
        raise ConfigError(f"--translate-x must be MIN,MAX with -1 < MIN <= MAX < 1, got {text!r}")
    return tx


@command(seg_app, "train")
def train(
    data: List[Path] = typer.Option(..., "--data", help="Shard files (*.h5), folders of shards or manifest.json files; repeatable."),
    out: Path = typer.Option(..., "--out", help="Run directory (checkpoints, metrics, config)."),
    model: str = typer.Option("handseg-8", "--model", help="Registered seg model: handseg-8/16/32/64."),
    epochs: int = typer.Option(30, "--epochs", min=1, help="Total number of epochs."),
    batch_size: int = typer.Option(32, "--batch-size", min=1, help="Batch size per process (thesis: 32)."),
    lr: float = typer.Option(2e-4, "--lr", help="Adam learning rate (thesis: 2e-4)."),
    beta1: float = typer.Option(0.5, "--beta1", help="Adam beta1 (thesis: 0.5)."),
    beta2: float = typer.Option(0.999, "--beta2", help="Adam beta2 (thesis: 0.999)."),
    val_recordings: Optional[List[str]] = typer.Option(
        None, "--val-recordings", help="Recording ids held out for validation (repeatable)."),
    val_fraction: float = typer.Option(0.2, "--val-fraction", help="Fraction of recordings held out when "
                                       "--val-recordings is not given (0 = no validation; best.pt then follows "
                                       "the training loss)."),
    include_unreviewed: bool = typer.Option(False, "--include-unreviewed",
                                            help="Also train on unreviewed (auto-labelled) frames."),
    lr_schedule: str = typer.Option("constant", "--lr-schedule",
                                    help="constant (thesis) or cosine (decays to 0 over --epochs)."),
    class_weights: str = typer.Option("none", "--class-weights", help="Cross-entropy class weights: none, auto "
                                      "(inverse sqrt pixel frequency) or w_bg,w_left,w_right."),
    crop: Optional[str] = typer.Option(None, "--crop", help="Train on WxH windows of the (augmented) frames, 70% "
                                       "of them around a hand (multiples of 16, e.g. 160x128); validation and "
                                       "eval stay on whole frames."),
    ema: float = typer.Option(0.0, "--ema", help="Average the weights over training with this decay per step "
                              "(e.g. 0.999; 0 = off); checkpoints then hold the averaged weights."),
    augment: bool = typer.Option(True, "--augment/--no-augment",
                                 help="Thesis augmentation: rotation ±45°, shift [-20,52]% W / ±20% H, flip."),
    translate_x: str = typer.Option("-0.20,0.52", "--translate-x", help="Augmentation shift range MIN,MAX as "
                                    "fractions of the width (thesis: -0.20,0.52)."),
    flip_prob: float = typer.Option(0.5, "--flip-prob", min=0.0, max=1.0,
                                    help="Probability of the mirror flip (hands swapped); thesis 0.5."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last.pt."),
    force: bool = typer.Option(False, "--force", help="Start over even if --out already has a checkpoint."),
    workers: int = typer.Option(2, "--workers", min=0, help="DataLoader worker processes per training process."),
    cache: bool = typer.Option(False, "--cache", help="Keep resized frames in RAM after epoch 1 (~154 KB/frame; "
                               "use with --workers 0)."),
    seed: int = typer.Option(0, "--seed", help="Seed of initialisation, shuffling, augmentation and split."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA if present), cpu, cuda or cuda:N."),
    size: str = typer.Option("320x240", "--size", help="Network input WxH in pixels (multiples of 16)."),
    threads: int = typer.Option(0, "--threads", min=0, help="CPU threads for torch (0 = torch's default)."),
    allow_incomplete: bool = ALLOW_INCOMPLETE,
    quiet: bool = QUIET,
) -> None:
    """Train HandSeg on glovelabel shards (Adam, per-pixel cross-entropy); checkpoints every epoch.

    Multi-GPU or multi-process:

        torchrun --nproc_per_node N -m hpe_train.cli seg train ...
    """
    import torch

    from hpe_train.seg.augment import AugmentParams
    from hpe_train.seg.train import TrainConfig
    from hpe_train.seg.train import train as run_train

    if threads:
        torch.set_num_threads(threads)
    wh = _parse_wh(size, "--size", "320x240")
    crop_wh = _parse_wh(crop, "--crop", "160x128") if crop else None
    aug = AugmentParams(translate_x=_parse_translate_x(translate_x), flip_prob=flip_prob)
    cfg = TrainConfig(data=tuple(map(str, data)), out=str(out), model=model, epochs=epochs, batch_size=batch_size,
                      lr=lr, betas=(beta1, beta2), val_recordings=tuple(val_recordings or ()),
                      val_fraction=val_fraction, include_unreviewed=include_unreviewed, augment=augment,
                      workers=workers, seed=seed, device=device, size=wh, cache=cache,
                      class_weights=class_weights, lr_schedule=lr_schedule, ema=ema, crop=crop_wh,
                      augment_params=aug, allow_incomplete=allow_incomplete)
    if not allow_incomplete:
        from hpe_train.seg.dataset import discover_shards

        discover_shards(cfg.data)  # an incomplete set is refused before the run folder is made
    with _run_dir_lock(out, f"seg train {out.name}"):
        summary = run_train(cfg, resume=resume, force=force, progress=not quiet)
    best = summary["best"]
    if summary["is_main"]:
        typer.echo(f"trained {summary['model']} for {summary['epochs']} epochs in {summary['wall_s']:.0f} s; "
                   f"best epoch {best['epoch']} ({best['criterion']} {best['score']:.4f}); "
                   f"checkpoints in {summary['run_dir']}")


@command(seg_app, "eval")
def eval_(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="Checkpoint (RUN/best.pt or RUN/last.pt)."),
    data: List[Path] = typer.Option(..., "--data", help="Test shard files, folders or manifest.json files (held-out recordings)."),
    out: Path = typer.Option(..., "--out", help="Report folder (report.md, report.json, PNGs)."),
    include_unreviewed: bool = typer.Option(False, "--include-unreviewed",
                                            help="Also evaluate on unreviewed (auto-labelled) frames."),
    batch_size: int = typer.Option(16, "--batch-size", min=1, help="Frames per forward pass."),
    workers: int = typer.Option(0, "--workers", min=0, help="DataLoader worker processes."),
    samples: int = typer.Option(6, "--samples", min=0, help="Frames shown in samples.png."),
    median: int = typer.Option(0, "--median", min=0,
                               help="Median blur kernel (px, odd) before the largest-component step (0 = none)."),
    split_fraction: float = typer.Option(
        0.25, "--split-fraction", min=0.0, max=1.0,
        help="Component vote: a foreground component whose minority hand covers at least this fraction "
             "is taken as two touching hands and keeps per-pixel labels (1 = always vote)."),
    tta_flip: bool = typer.Option(False, "--tta-flip",
                                  help="Average the prediction with that of the mirrored frame (hands "
                                       "swapped back); twice the network time. Not in the thesis."),
    device: str = typer.Option("auto", "--device", help="auto, cpu, cuda or cuda:N."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing report in --out."),
    allow_incomplete: bool = ALLOW_INCOMPLETE,
    quiet: bool = QUIET,
) -> None:
    """Evaluate a checkpoint: global confusion matrix, per-class precision / recall / F1 (raw, with
    the thesis's largest-component post-processing, and with the component vote), as Markdown + JSON + PNG."""
    from glovelabel.errors import ConfigError
    from hpe_train.seg.evaluate import evaluate
    from hpe_train.seg.report import check_out_dir, write_eval_report

    if median and median % 2 == 0:
        raise ConfigError(f"--median must be odd, got {median}")
    check_out_dir(out, "report.json", force)  # refuse before spending time on the evaluation
    res = evaluate(checkpoint, [str(p) for p in data], include_unreviewed=include_unreviewed,
                   batch_size=batch_size, workers=workers, device=device, n_samples=samples,
                   median_ksize=median, split_fraction=split_fraction, tta_flip=tta_flip, progress=not quiet,
                   allow_incomplete=allow_incomplete)
    write_eval_report(res, out, force=True)
    typer.echo(f"raw argmax:\n{res.raw}\nlargest component per hand:\n{res.post}\n"
               f"component vote:\n{res.vote}\nreport: {out / 'report.md'}")


@command(seg_app, "report")
def report(
    run_dir: Path = typer.Argument(..., help="A `seg train` run directory."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder (default RUN_DIR/report)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing training report."),
) -> None:
    """Training report of a run: per-epoch loss and validation F1 table (Markdown) and curves (PNG)."""
    from hpe_train.seg.report import write_training_report

    dest = write_training_report(run_dir, out or run_dir / "report", force=force)
    typer.echo(f"report: {dest / 'training.md'}")


@command(seg_app, "compare")
def compare(
    run_dirs: List[Path] = typer.Argument(..., help="Run directories, each with eval/report.json (or report folders)."),
    out: Path = typer.Option(..., "--out", help="Output folder for comparison.md / .json / PNGs."),
    iters: int = typer.Option(30, "--iters", min=1, help="Timed forward passes per model for ms/frame."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing comparison."),
) -> None:
    """Compare HandSeg variants (thesis Table 1, Figures 5-7): P / R / F1 per hand, params,
    mult-adds and CPU ms/frame (batch 1, one thread) in one report."""
    from hpe_train.seg.compare import compare_runs

    rows = compare_runs([str(r) for r in run_dirs], out, iters=iters, force=force)
    for r in rows:
        typer.echo(f"{r['model']:<12} params {r['params']:>10,}  {r['mult_adds'] / 1e6:8.2f} M mult-adds  "
                   f"{r['ms_per_frame']:6.2f} ms  F1 left {r['raw']['classes']['left']['f1']:.4f}  "
                   f"right {r['raw']['classes']['right']['f1']:.4f}")
    typer.echo(f"comparison: {out / 'comparison.md'}")


@command(seg_app, "export")
def export(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="Checkpoint to export."),
    fmt: str = typer.Option("onnx", "--format", help="torchscript or onnx."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output file (default next to the checkpoint)."),
    opset: int = typer.Option(17, "--opset", help="ONNX opset version."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
) -> None:
    """Export a checkpoint to TorchScript (.pt) or ONNX (.onnx) and check it against PyTorch."""
    from hpe_train.seg.export import export as run_export

    dest = out or checkpoint.with_suffix(".onnx" if fmt == "onnx" else ".ts.pt")
    res = run_export(checkpoint, dest, fmt, force=force, opset=opset)
    typer.echo(f"wrote {res['path']} ({fmt}); max |logit diff| vs PyTorch {res['max_abs_diff']:.2e}")


def register(app: typer.Typer) -> None:
    app.add_typer(seg_app, name="seg")
