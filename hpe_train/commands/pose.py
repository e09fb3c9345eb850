"""``hpe-train import-msra`` and the ``hpe-train pose`` group (train, loo, eval, report).

The training options ``pose train`` and ``pose loo`` share are declared once below, with their
defaults: the thesis's §6.7 recipe, the same as :class:`hpe_train.pose.train.TrainConfig`'s.
"""

from __future__ import annotations

from pathlib import Path

import typer

from glovelabel.cliutil import command

pose_app = typer.Typer(help="3D hand pose: train, evaluate, leave-one-subject-out, reports.", no_args_is_help=True)

DATA = typer.Option(..., help="Folder of pose shards (from `hpe-train import-msra`).")
DEVICE_HELP = "auto (CUDA when present), cpu, cuda or cuda:N."
PROGRESS = typer.Option(True, help="Show progress bars.")

# Training options (pose train, pose loo); --device is per command, its help differs.
MODEL = typer.Option("crossinfomobilenet-640", help="Registered pose model (see `hpe-train profile --list`).")
EPOCHS = typer.Option(30, min=1, help="Training epochs.")
BATCH_SIZE = typer.Option(128, min=1, help="Global batch size (under torchrun each process takes "
                          "batch/processes).")
LR = typer.Option(1e-3, help="Adam learning rate.")
WEIGHT_DECAY = typer.Option(1e-5, help="Adam weight decay.")
LR_DECAY = typer.Option(0.97, help="Learning-rate factor applied after every epoch (ExponentialLR).")
HEATMAP_WEIGHT = typer.Option(0.01, help="Weight of the three heatmap MSE terms in the loss.")
CUBE_MM = typer.Option(175.0, help="Edge of the crop cube around the centre of mass, mm.")
AUGMENT = typer.Option(True, help="On-line augmentation (one of none / CoM offset / scale / rotation per sample).")
WORKERS = typer.Option(2, min=0, help="DataLoader worker processes.")
SEED = typer.Option(0, help="Random seed (shuffling and augmentation depend only on seed, epoch and sample).")
THREADS = typer.Option(0, min=0, help="torch CPU threads (0: torch's default).")
MAX_TRAIN_FRAMES = typer.Option(0, min=0, help="Use only this many evenly spaced training frames (0: all); for "
                                "quick runs.")
CHANNELS_LAST = typer.Option(True, help="NHWC memory format (faster depthwise convolutions on CPU).")

# The TrainConfig fields the commands take straight from the options above (and --device).
_TRAINING = ("model", "epochs", "batch_size", "lr", "weight_decay", "lr_decay", "heatmap_weight", "cube_mm",
             "augment", "workers", "seed", "device", "threads", "max_train_frames", "channels_last")


def _split(text: str | None) -> list[str] | None:
    if not text:
        return None
    return [t.strip() for t in text.split(",") if t.strip()]


def _config(params: dict, **fields):
    """A ``TrainConfig`` from a command's parsed options (``ctx.params``) and the given fields."""
    from hpe_train.pose.train import TrainConfig

    return TrainConfig(**{k: params[k] for k in _TRAINING}, **fields)


def import_msra(
    root: Path = typer.Argument(..., help="MSRA15 root folder holding P0..P8 (or a synthetic copy)."),
    out: Path = typer.Option(..., "-o", "--out", help="Output folder for the pose shards (one .h5 per subject)."),
    subjects: str = typer.Option(None, help="Comma-separated subjects to import, e.g. P0,P1 (default: all)."),
    y_convention: str = typer.Option("auto", help="Sign of the stored y: auto (detect), up or down. An explicit "
                                     "value is still checked against the depth."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing shards."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Import MSRA15 (depth .bin + joint.txt) into pose shards; prints the detected y convention."""
    from hpe_train.pose.msra import import_msra as run

    res = run(root, out, _split(subjects), force=force, y_convention=y_convention, progress=progress,
              log=typer.echo)
    typer.echo(f"wrote {len(res.shards)} shard(s), {res.frames} frames, to {out}")


@command(pose_app, "train")
def train(
    ctx: typer.Context,
    data: Path = DATA,
    out: Path = typer.Option(..., help="Run folder (checkpoints, metrics, eval)."),
    test_subjects: str = typer.Option(..., help="Held-out subject(s), comma-separated, e.g. P2."),
    train_subjects: str = typer.Option(None, help="Training subjects (default: all others)."),
    model: str = MODEL,
    epochs: int = EPOCHS,
    batch_size: int = BATCH_SIZE,
    lr: float = LR,
    weight_decay: float = WEIGHT_DECAY,
    lr_decay: float = LR_DECAY,
    heatmap_weight: float = HEATMAP_WEIGHT,
    cube_mm: float = CUBE_MM,
    augment: bool = AUGMENT,
    workers: int = WORKERS,
    seed: int = SEED,
    device: str = typer.Option("auto", help=DEVICE_HELP),
    threads: int = THREADS,
    max_train_frames: int = MAX_TRAIN_FRAMES,
    channels_last: bool = CHANNELS_LAST,
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/last.pt (same options)."),
    force: bool = typer.Option(False, "--force", help="Start over, replacing a run in OUT."),
    progress: bool = PROGRESS,
) -> None:
    """Train a pose model on pose shards; evaluate it and the mean-pose baseline on held-out subjects.

    Multi-GPU (DistributedDataParallel):

        torchrun --nproc_per_node N -m hpe_train.cli pose train ...
    """
    from hpe_train.pose.train import train as run_train

    cfg = _config(ctx.params, data=str(data), out=str(out), test_subjects=tuple(_split(test_subjects) or ()),
                  train_subjects=tuple(_split(train_subjects) or ()))
    run_train(cfg, resume=resume, force=force, progress=progress, log=typer.echo)


@command(pose_app, "loo")
def loo(
    ctx: typer.Context,
    data: Path = DATA,
    out: Path = typer.Option(..., help="Run folder: one fold-<subject>/ per held-out subject, report/ at the end."),
    subjects: str = typer.Option(None, help="Folds to run, comma-separated (default: every subject)."),
    fold: str = typer.Option(None, help="Run only this fold (subject name or index), e.g. one per GPU."),
    fold_devices: str = typer.Option(None, help="Run folds concurrently as child processes, one per device in "
                                     "this list, e.g. cuda:0,cuda:1."),
    model: str = MODEL,
    epochs: int = EPOCHS,
    batch_size: int = BATCH_SIZE,
    lr: float = LR,
    weight_decay: float = WEIGHT_DECAY,
    lr_decay: float = LR_DECAY,
    heatmap_weight: float = HEATMAP_WEIGHT,
    cube_mm: float = CUBE_MM,
    augment: bool = AUGMENT,
    workers: int = WORKERS,
    seed: int = SEED,
    device: str = typer.Option("auto", help=DEVICE_HELP + " (in-process folds)"),
    threads: int = THREADS,
    max_train_frames: int = MAX_TRAIN_FRAMES,
    channels_last: bool = CHANNELS_LAST,
    progress: bool = PROGRESS,
) -> None:
    """Leave-one-subject-out: one model per held-out subject (finished folds skipped, interrupted resumed).

    Writes OUT/report when every fold is done.
    """
    from hpe_train.pose.loo import run_loo

    cfg = _config(ctx.params, data=str(data), out=str(out))
    states = run_loo(cfg, out, _split(subjects), fold_devices=_split(fold_devices), only_fold=fold,
                     progress=progress, log=typer.echo)
    left = [s for s, v in states.items() if v != "done"]
    if left:
        typer.echo(f"folds not finished yet: {', '.join(left)} (report written when all are done)")


@command(pose_app, "eval")
def evaluate(
    run: Path = typer.Argument(..., help="A run folder (with last.pt) of `hpe-train pose train`."),
    data: Path = typer.Option(None, help="Pose shards to evaluate on (default: the run's --data)."),
    subjects: str = typer.Option(None, help="Subjects to evaluate (default: the run's test subjects)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    device: str = typer.Option("auto", help=DEVICE_HELP),
) -> None:
    """Evaluate a run's last checkpoint: mean / per-joint error and the mean-pose baseline, in mm."""
    import json

    from hpe_train.pose.train import evaluate_run

    res = evaluate_run(run, data=str(data) if data else None, subjects=_split(subjects), device=device)
    if as_json:
        typer.echo(json.dumps(res))
        return
    typer.echo(res["text"])


@command(pose_app, "report")
def report(
    run: Path = typer.Argument(..., help="A finished `pose train` or `pose loo` run folder."),
    out: Path = typer.Option(None, help="Report folder (default: RUN/report)."),
) -> None:
    """Write report.md, report.json and PNG figures for a run, the mean-pose baseline beside the network.

    Figures: per-subject error, per-joint error, frames within 0-80 mm, training curves.
    """
    from hpe_train.pose.report import write_report

    typer.echo(f"wrote {write_report(run, out or run / 'report')}")


def register(app: typer.Typer) -> None:
    command(app, "import-msra")(import_msra)
    app.add_typer(pose_app, name="pose")
