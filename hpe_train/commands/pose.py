"""``hpe-train import-msra`` and the ``hpe-train pose`` group (train, eval, loo, report)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def _split(text: str | None) -> list[str] | None:
    if not text:
        return None
    return [t.strip() for t in text.split(",") if t.strip()]


def register(app: typer.Typer) -> None:
    @app.command("import-msra")
    def import_msra(
        root: Path = typer.Argument(..., help="MSRA15 root folder holding P0..P8 (or a synthetic copy)."),
        out: Path = typer.Option(..., "-o", "--out", help="Output folder for the pose shards (one .h5 per subject)."),
        subjects: str = typer.Option(None, help="Comma-separated subjects to import, e.g. P0,P1 (default: all)."),
        y_convention: str = typer.Option("auto", help="Sign of the stored y: auto (detect), up or down. "
                                                      "An explicit value is still checked against the depth."),
        force: bool = typer.Option(False, "--force", help="Overwrite existing shards."),
        progress: bool = typer.Option(True, help="Show a progress bar."),
    ) -> None:
        """Import MSRA15 (depth .bin + joint.txt) into pose shards; prints the detected y convention."""
        from hpe_train.pose.msra import import_msra as run

        res = run(root, out, _split(subjects), force=force, y_convention=y_convention, progress=progress,
                  log=typer.echo)
        typer.echo(f"wrote {len(res.shards)} shard(s), {res.frames} frames, to {out}")

    pose = typer.Typer(help="3D hand pose: train, evaluate, leave-one-subject-out, reports.",
                       no_args_is_help=True)
    app.add_typer(pose, name="pose")
    _register_pose(pose)


_H = {
    "data": "Folder of pose shards (from `hpe-train import-msra`).",
    "model": "Registered pose model (see `hpe-train profile --list`).",
    "epochs": "Training epochs.",
    "batch_size": "Global batch size (under torchrun each process takes batch/processes).",
    "lr": "Adam learning rate.",
    "weight_decay": "Adam weight decay.",
    "lr_decay": "Learning-rate factor applied after every epoch (ExponentialLR).",
    "heatmap_weight": "Weight of the three heatmap MSE terms in the loss.",
    "cube_mm": "Edge of the crop cube around the centre of mass, mm.",
    "augment": "On-line augmentation (one of none / CoM offset / scale / rotation per sample).",
    "workers": "DataLoader worker processes.",
    "seed": "Random seed (shuffling and augmentation depend only on seed, epoch and sample).",
    "device": "auto (CUDA when present), cpu, cuda or cuda:N.",
    "threads": "torch CPU threads (0: torch's default).",
    "max_train_frames": "Use only this many evenly spaced training frames (0: all); for quick runs.",
    "channels_last": "NHWC memory format (faster depthwise convolutions, ~1.45x on CPU).",
}


# The training options `pose train` and `pose loo` share (defaults stay in the signatures: the
# thesis's §6.7 recipe, see hpe_train.pose.train.TrainConfig).
_Model = Annotated[str, typer.Option(help=_H["model"])]
_Epochs = Annotated[int, typer.Option(min=1, help=_H["epochs"])]
_BatchSize = Annotated[int, typer.Option(min=1, help=_H["batch_size"])]
_Lr = Annotated[float, typer.Option(help=_H["lr"])]
_WeightDecay = Annotated[float, typer.Option(help=_H["weight_decay"])]
_LrDecay = Annotated[float, typer.Option(help=_H["lr_decay"])]
_HeatmapWeight = Annotated[float, typer.Option(help=_H["heatmap_weight"])]
_CubeMm = Annotated[float, typer.Option(help=_H["cube_mm"])]
_Augment = Annotated[bool, typer.Option(help=_H["augment"])]
_Workers = Annotated[int, typer.Option(min=0, help=_H["workers"])]
_Seed = Annotated[int, typer.Option(help=_H["seed"])]
_Threads = Annotated[int, typer.Option(min=0, help=_H["threads"])]
_MaxTrainFrames = Annotated[int, typer.Option(min=0, help=_H["max_train_frames"])]
_ChannelsLast = Annotated[bool, typer.Option(help=_H["channels_last"])]


def _config(**kw):
    from hpe_train.pose.train import TrainConfig

    return TrainConfig(**kw)


def _register_pose(pose: typer.Typer) -> None:
    @pose.command("train")
    def train_cmd(
        data: Path = typer.Option(..., help=_H["data"]),
        out: Path = typer.Option(..., help="Run folder (checkpoints, metrics, eval)."),
        test_subjects: str = typer.Option(..., help="Held-out subject(s), comma-separated, e.g. P2."),
        train_subjects: str = typer.Option(None, help="Training subjects (default: all others)."),
        model: _Model = "crossinfomobilenet-640",
        epochs: _Epochs = 30,
        batch_size: _BatchSize = 128,
        lr: _Lr = 1e-3,
        weight_decay: _WeightDecay = 1e-5,
        lr_decay: _LrDecay = 0.97,
        heatmap_weight: _HeatmapWeight = 0.01,
        cube_mm: _CubeMm = 175.0,
        augment: _Augment = True,
        workers: _Workers = 2,
        seed: _Seed = 0,
        device: str = typer.Option("auto", help=_H["device"]),
        threads: _Threads = 0,
        max_train_frames: _MaxTrainFrames = 0,
        channels_last: _ChannelsLast = True,
        resume: bool = typer.Option(False, "--resume", help="Continue from OUT/last.pt (same options)."),
        force: bool = typer.Option(False, "--force", help="Start over, replacing a run in OUT."),
        progress: bool = typer.Option(True, help="Show progress bars."),
    ) -> None:
        """Train a pose model on pose shards; evaluate it and the mean-pose baseline on held-out subjects.

        Multi-GPU: `torchrun --nproc_per_node N -m hpe_train.cli pose train ...` (DistributedDataParallel).
        """
        from hpe_train.pose.train import train

        cfg = _config(data=str(data), out=str(out), model=model, test_subjects=tuple(_split(test_subjects) or ()),
                      train_subjects=tuple(_split(train_subjects) or ()), epochs=epochs, batch_size=batch_size,
                      lr=lr, weight_decay=weight_decay, lr_decay=lr_decay, heatmap_weight=heatmap_weight,
                      cube_mm=cube_mm, augment=augment, workers=workers, seed=seed, device=device,
                      threads=threads, max_train_frames=max_train_frames, channels_last=channels_last)
        train(cfg, resume=resume, force=force, progress=progress, log=typer.echo)

    @pose.command("loo")
    def loo_cmd(
        data: Path = typer.Option(..., help=_H["data"]),
        out: Path = typer.Option(..., help="Run folder: one fold-<subject>/ per held-out subject, report/ at the end."),
        subjects: str = typer.Option(None, help="Folds to run, comma-separated (default: every subject)."),
        fold: str = typer.Option(None, help="Run only this fold (subject name or index), e.g. one per GPU."),
        fold_devices: str = typer.Option(None, help="Run folds concurrently as child processes, one per "
                                                    "device in this list, e.g. cuda:0,cuda:1."),
        model: _Model = "crossinfomobilenet-640",
        epochs: _Epochs = 30,
        batch_size: _BatchSize = 128,
        lr: _Lr = 1e-3,
        weight_decay: _WeightDecay = 1e-5,
        lr_decay: _LrDecay = 0.97,
        heatmap_weight: _HeatmapWeight = 0.01,
        cube_mm: _CubeMm = 175.0,
        augment: _Augment = True,
        workers: _Workers = 2,
        seed: _Seed = 0,
        device: str = typer.Option("auto", help=_H["device"] + " (in-process folds)"),
        threads: _Threads = 0,
        max_train_frames: _MaxTrainFrames = 0,
        channels_last: _ChannelsLast = True,
        progress: bool = typer.Option(True, help="Show progress bars."),
    ) -> None:
        """Leave-one-subject-out: one model per held-out subject (finished folds skipped, interrupted resumed).

        Writes OUT/report when every fold is done.
        """
        from hpe_train.pose.loo import run_loo

        cfg = _config(data=str(data), out=str(out), model=model, epochs=epochs, batch_size=batch_size, lr=lr,
                      weight_decay=weight_decay, lr_decay=lr_decay, heatmap_weight=heatmap_weight,
                      cube_mm=cube_mm, augment=augment, workers=workers, seed=seed, device=device,
                      threads=threads, max_train_frames=max_train_frames, channels_last=channels_last)
        states = run_loo(cfg, out, _split(subjects), fold_devices=_split(fold_devices), only_fold=fold,
                         progress=progress, log=typer.echo)
        left = [s for s, v in states.items() if v != "done"]
        if left:
            typer.echo(f"folds not finished yet: {', '.join(left)} (report written when all are done)")

    @pose.command("eval")
    def eval_cmd(
        run: Path = typer.Argument(..., help="A run folder (with last.pt) of `hpe-train pose train`."),
        data: Path = typer.Option(None, help="Pose shards to evaluate on (default: the run's --data)."),
        subjects: str = typer.Option(None, help="Subjects to evaluate (default: the run's test subjects)."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
        device: str = typer.Option("auto", help=_H["device"]),
    ) -> None:
        """Evaluate a run's last checkpoint: mean / per-joint error and the mean-pose baseline, in mm."""
        import json

        from hpe_train.pose.train import evaluate_run

        res = evaluate_run(run, data=str(data) if data else None, subjects=_split(subjects), device=device)
        if as_json:
            typer.echo(json.dumps(res))
            return
        typer.echo(res["text"])

    @pose.command("report")
    def report_cmd(
        run: Path = typer.Argument(..., help="A finished `pose train` or `pose loo` run folder."),
        out: Path = typer.Option(None, help="Report folder (default: RUN/report)."),
    ) -> None:
        """Write report.md, report.json and PNG figures for a run, the mean-pose baseline beside the network.

        Figures: per-subject error, per-joint error, frames within 0-80 mm, training curves.
        """
        from hpe_train.pose.report import write_report

        typer.echo(f"wrote {write_report(run, out or run / 'report')}")
