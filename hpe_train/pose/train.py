"""Pose training (§6.6-6.7) on pose shards, with held-out test subjects, resume, AMP and DDP.

A run folder holds ``config.json``, ``last.pt`` (every epoch, atomic), ``metrics.jsonl`` /
``metrics.csv`` (engine MetricLogger: train loss, lr, test error per epoch), and when training has
finished ``eval.npz`` (per-frame errors of the network and of the mean-pose baseline),
``eval.json`` (summary) and last ``done.json``: a run with ``done.json`` is complete.
The reported model is the LAST epoch's: choosing the best epoch on the test subject would
leak the test set into model selection.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from glovelabel import __version__
from glovelabel.errors import ConfigError, TrainingError

DONE = "done.json"


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a pose training run (stored in config.json and the checkpoints)."""

    data: str
    out: str
    model: str = "crossinfomobilenet-640"
    test_subjects: tuple[str, ...] = ()
    train_subjects: tuple[str, ...] = ()  # empty: every subject not held out
    epochs: int = 30
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-5
    lr_decay: float = 0.97  # ExponentialLR gamma, applied once per epoch
    heatmap_weight: float = 0.01
    cube_mm: float = 175.0
    augment: bool = True
    workers: int = 2
    seed: int = 0
    device: str = "auto"
    threads: int = 0  # torch CPU threads; 0 keeps torch's default
    max_train_frames: int = 0  # 0 = all; >0 subsamples the training set evenly (quick runs)
    channels_last: bool = True  # NHWC: faster CrossInfoMobileNet training on CPU (depthwise convs; ADR 0006)
    model_kwargs: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-able form (config.json and the checkpoints' ``config``)."""
        d = asdict(self)
        d["test_subjects"] = list(self.test_subjects)
        d["train_subjects"] = list(self.train_subjects)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        d["test_subjects"] = tuple(d.get("test_subjects", ()))
        d["train_subjects"] = tuple(d.get("train_subjects", ()))
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


# Options that may differ between an interrupted run and its resumption without changing the result.
_RESUME_FREE = ("out", "workers", "device", "threads", "epochs", "data", "channels_last")


def split_subjects(subjects: list[str], test: tuple[str, ...], train: tuple[str, ...]) -> tuple[list[str], list[str]]:
    """Validate a subject split; returns (train, test) lists. Test subjects never train."""
    for s in (*test, *train):
        if s not in subjects:
            raise ConfigError(f"subject {s} is not in the data (have {', '.join(subjects)})")
    if not test:
        raise ConfigError("give --test-subjects (e.g. P0): the held-out subject(s) to evaluate on")
    overlap = set(test) & set(train)
    if overlap:
        raise ConfigError(f"subject(s) {', '.join(sorted(overlap))} both in train and test")
    tr = list(train) if train else [s for s in subjects if s not in test]
    if not tr:
        raise ConfigError("no training subjects left after holding out the test subjects")
    return tr, list(test)


def _check_model(name: str) -> None:
    from hpe_train.models.registry import get_entry

    entry = get_entry(name)
    if entry.task != "pose":
        raise ConfigError(f"model {name!r} is a {entry.task} model; pose models: {', '.join(_pose_models())}")
    if tuple(entry.input_shape) != (1, 96, 96):
        raise ConfigError(f"model {name!r} expects input {entry.input_shape}; pose crops are (1, 96, 96)")


def _model_for(cfg: TrainConfig):
    from hpe_train.models.registry import create_model

    _check_model(cfg.model)
    return create_model(cfg.model, **cfg.model_kwargs)


def _pose_models() -> list[str]:
    from hpe_train.models.registry import list_models

    return list_models(task="pose")


def _subsample(ds, n: int):
    import torch

    if n <= 0 or n >= len(ds):
        return ds
    idx = np.linspace(0, len(ds) - 1, n).round().astype(int)
    sub = torch.utils.data.Subset(ds, idx.tolist())
    # The engine forwards set_epoch to the dataset; keep augmentation per epoch on the Subset too.
    sub.set_epoch = ds.set_epoch
    return sub


def predict(model, ds, ctx, batch_size: int = 256, workers: int = 0) -> dict:
    """Run ``model`` (eval mode) on every crop of ``ds``; returns numpy arrays: ``pred_mm``,
    ``gt_mm`` (N, 21, 3) camera mm, ``com_mm`` (N, 3), ``cube_mm`` (N,), ``subject`` (N,)."""
    import torch

    from hpe_train.engine import autocast, unwrap
    from hpe_train.pose.preprocess import denormalise_batch

    m = unwrap(model)
    was = m.training
    m.eval()
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=workers)
    out = {k: [] for k in ("pred_mm", "gt_mm", "com_mm", "cube_mm", "subject")}
    with torch.inference_mode():
        for b in loader:
            with autocast(ctx):
                y = m(b["depth"].to(ctx.device, non_blocking=True))
            jn = y["joints"].float().cpu().numpy()
            out["pred_mm"].append(denormalise_batch(jn, b["com_mm"].numpy(), b["cube_mm"].numpy()))
            out["gt_mm"].append(b["joints_mm"].numpy().astype(np.float64))
            out["com_mm"].append(b["com_mm"].numpy().astype(np.float64))
            out["cube_mm"].append(b["cube_mm"].numpy().astype(np.float64))
            out["subject"].append(b["subject"].numpy())
    m.train(was)
    return {k: np.concatenate(v) for k, v in out.items()}


def train(cfg: TrainConfig, *, resume: bool = False, force: bool = False, progress: bool = True,
          log=print) -> dict:
    """Train one model; evaluate the network and the mean-pose baseline on the test subjects.

    ``resume``: continue from ``OUT/last.pt`` when present (the config must match). Without
    ``resume`` or ``force`` an existing run folder is refused. Returns the eval summary dict.
    Under torchrun it runs as DistributedDataParallel, the global batch split across the ranks;
    a NaN loss on any rank stops every rank with the same error.
    """
    from hpe_train.pose.shards import open_dataset_dir

    out = Path(cfg.out)
    if cfg.epochs < 1 or cfg.batch_size < 1:
        raise ConfigError("--epochs and --batch-size must be positive")
    if (out / DONE).exists() and not force:
        if resume:
            log(f"{out}: already finished (done.json); nothing to do")
            return json.loads((out / "eval.json").read_text())
        raise ConfigError(f"{out}: a finished run is there; pass --force to retrain or choose another --out")
    if (out / "last.pt").exists() and not (resume or force):
        raise ConfigError(f"{out}: holds a checkpoint; pass --resume to continue it or --force to start over")

    shards = open_dataset_dir(cfg.data)
    names = split_subjects(list(shards), cfg.test_subjects, cfg.train_subjects)
    _check_model(cfg.model)
    # torch is imported only now, so bad options and data fail within a fraction of a second.
    from hpe_train import engine

    with engine.distributed(cfg.device) as ctx:
        return _train(cfg, ctx, shards, names, resume and not force, progress, log)


def _train(cfg: TrainConfig, ctx, shards: dict, names: tuple[list[str], list[str]], resume: bool, progress: bool,
           log) -> dict | None:
    import torch

    from glovelabel.atomic import write_json
    from hpe_train import engine
    from hpe_train.pose.dataset import PoseCropDataset

    out, (tr_names, te_names) = Path(cfg.out), names
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    engine.seed_everything(cfg.seed)
    train_ds = PoseCropDataset([shards[s] for s in tr_names], augment=cfg.augment, cube_mm=cfg.cube_mm,
                               seed=cfg.seed)
    test_ds = PoseCropDataset([shards[s] for s in te_names], augment=False, cube_mm=cfg.cube_mm)
    fit_ds = _subsample(train_ds, cfg.max_train_frames)
    state = _make_state(cfg, ctx)
    ckpt = engine.Checkpointer(out, cfg.to_dict(), is_main=ctx.is_main, keep_best=False)
    resumed = resume and ckpt.last.exists()
    start = _resume(cfg, state, ckpt, ctx, log) if resumed else 0
    if not resumed and ctx.is_main:
        out.mkdir(parents=True, exist_ok=True)
        for p in (out / DONE, out / "eval.json", out / "eval.npz"):
            p.unlink(missing_ok=True)
    if ctx.is_main:
        write_json(out / "config.json", {"tool_version": __version__, **cfg.to_dict(),
                                         "train_subject_list": tr_names, "test_subject_list": te_names})
    logger = engine.MetricLogger(out, enabled=ctx.is_main, resume_step=start if start else None)
    # --batch-size is the global batch (thesis: 128 = 2 GPUs x 64): each rank takes its share.
    loader = engine.make_loader(fit_ds, max(1, cfg.batch_size // ctx.world_size), shuffle=True, ctx=ctx,
                                workers=cfg.workers, seed=cfg.seed, drop_last=len(fit_ds) > cfg.batch_size)
    with engine.Progress(progress and ctx.is_main, cfg.epochs, start, len(loader)) as bar:
        engine.fit(_task(cfg, ctx, test_ds, log), state, loader, ctx, epochs=cfg.epochs, start=start,
                   checkpointer=ckpt, logger=logger, progress=bar)
    logger.close()
    summary = None
    if ctx.is_main:
        summary = _final_eval(cfg, state.model, ctx, train_ds, test_ds, tr_names, te_names)
        log(f"test {','.join(te_names)}: network {summary['network']['mean_error_mm']:.2f} mm, "
            f"mean-pose baseline {summary['baseline']['mean_error_mm']:.2f} mm")
    engine.barrier(ctx)
    return summary


def _make_state(cfg: TrainConfig, ctx):
    import torch

    from hpe_train import engine

    # channels_last (NHWC) is the faster layout for the depthwise convolutions on CPU (ADR 0006).
    fmt = torch.channels_last if cfg.channels_last else torch.contiguous_format
    model = engine.wrap_model(_model_for(cfg).to(memory_format=fmt), ctx)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay)
    return engine.TrainState(model, opt, sched, engine.make_scaler(ctx))


def _resume(cfg: TrainConfig, state, ckpt, ctx, log) -> int:
    """Load last.pt into ``state`` after checking it was saved with the same options; returns its epoch."""
    payload = ckpt.resume(state, map_location=ctx.device)
    old = TrainConfig.from_dict(payload["config"])
    diff = [k for k in cfg.__dataclass_fields__ if k not in _RESUME_FREE and getattr(old, k) != getattr(cfg, k)]
    if diff:
        raise ConfigError(f"{ckpt.last}: saved with different {', '.join(diff)}; use the same options "
                          f"or --force to start over")
    start = int(payload["epoch"])
    log(f"resuming {cfg.out} after epoch {start}")
    return start


def _task(cfg: TrainConfig, ctx, test_ds, log):
    """Joint + heatmap loss; after each epoch the test subjects' mean joint error (main rank)."""
    import torch

    from hpe_train import engine
    from hpe_train.pose.evaluate import PoseMetrics
    from hpe_train.pose.heatmaps import make_heatmaps_torch
    from hpe_train.pose.loss import pose_loss

    fmt = torch.channels_last if cfg.channels_last else torch.contiguous_format

    def loss(model, b):
        x = b["depth"].to(ctx.device, non_blocking=True).contiguous(memory_format=fmt)
        with engine.autocast(ctx):
            y = model(x)
        heat = make_heatmaps_torch(b["crop_px"].to(ctx.device))
        return pose_loss(y, b["joints"].to(ctx.device), heat, cfg.heatmap_weight)[0], len(x)

    def evaluate(model) -> dict:
        if not ctx.is_main:
            return {}
        pr = predict(model, test_ds, ctx)
        m = PoseMetrics()
        m.update(pr["pred_mm"], pr["gt_mm"])
        return {"test": {"mean_error_mm": m.compute()["mean_error_mm"]}}

    def train_metrics(s) -> dict:  # lr: the one after this epoch's decay step
        return {"loss": s.loss, "lr": s.lr_next, "epoch_s": s.seconds, "samples": s.samples}

    def on_epoch(epoch: int, metrics: dict) -> None:
        log(f"epoch {epoch + 1}/{cfg.epochs}: loss {metrics['train']['loss']:.5f}, test error "
            f"{metrics['test']['mean_error_mm']:.2f} mm, {metrics['train']['epoch_s']:.0f} s")

    return engine.Task(loss=loss, evaluate=evaluate, train_metrics=train_metrics, on_epoch=on_epoch)


def _final_eval(cfg, model, ctx, train_ds, test_ds, tr_names, te_names) -> dict:
    from glovelabel.atomic import atomic_path, write_json
    from hpe_train.pose.baseline import MeanPose
    from hpe_train.pose.evaluate import PoseMetrics, joint_errors

    out = Path(cfg.out)
    base = MeanPose.fit(train_ds.joints_mm(), train_ds.coms_mm(), cfg.cube_mm)
    pr = predict(model, test_ds, ctx)
    base_mm = base.predict(pr["com_mm"], pr["cube_mm"])
    net, bl = PoseMetrics(), PoseMetrics()
    net.update(pr["pred_mm"], pr["gt_mm"])
    bl.update(base_mm, pr["gt_mm"])
    gestures = np.concatenate([s.gesture for s in test_ds.shards])
    with atomic_path(out / "eval.npz", suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, net_err_mm=joint_errors(pr["pred_mm"], pr["gt_mm"]).astype(np.float32),
                                base_err_mm=joint_errors(base_mm, pr["gt_mm"]).astype(np.float32),
                                pred_mm=pr["pred_mm"].astype(np.float32), gt_mm=pr["gt_mm"].astype(np.float32),
                                subject=np.asarray([te_names[i] for i in pr["subject"]]), gesture=gestures)
    summary = {"tool_version": __version__, "model": cfg.model, "epochs": cfg.epochs,
               "train_subjects": tr_names, "test_subjects": te_names,
               "network": net.compute(), "baseline": {**bl.compute(), "mean_pose": base.to_dict()},
               "per_subject": {s: {"network_mm": float(net.errors[pr["subject"] == i].mean()),
                                   "baseline_mm": float(bl.errors[pr["subject"] == i].mean()),
                                   "frames": int((pr["subject"] == i).sum())}
                               for i, s in enumerate(te_names)}}
    write_json(out / "eval.json", summary)
    write_json(out / DONE, {"finished": True, "config": cfg.to_dict()})
    return summary


def evaluate_run(run: str | Path, data: str | None = None, subjects: list[str] | None = None,
                 device: str = "auto") -> dict:
    """Evaluate ``run/last.pt`` on ``subjects`` (default: its test subjects); errors in mm."""
    from hpe_train import engine
    from hpe_train.pose.baseline import MeanPose
    from hpe_train.pose.dataset import PoseCropDataset
    from hpe_train.pose.evaluate import PoseMetrics
    from hpe_train.pose.shards import open_dataset_dir

    run = Path(run)
    ck = run / "last.pt"
    if not ck.exists():
        raise TrainingError(f"{run}: no last.pt checkpoint here")

    from hpe_train.checkpoint import TASK_NAMES, checkpoint_task, read_checkpoint

    payload = read_checkpoint(ck)
    task = checkpoint_task(ck, payload)
    if task != "pose":  # a HandSeg run's checkpoint in a pose run folder: say so, not a KeyError
        raise TrainingError(f"{ck}: a {TASK_NAMES.get(task, task)} checkpoint ({payload['config']['model']}), "
                            "not a pose one")
    try:
        cfg = TrainConfig.from_dict(payload["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise TrainingError(f"{ck}: checkpoint config is not a pose training config ({type(e).__name__}: {e})") \
            from None
    shards = open_dataset_dir(data or cfg.data)
    subjects = subjects or list(cfg.test_subjects)
    for s in subjects:
        if s not in shards:
            raise ConfigError(f"subject {s} is not in {data or cfg.data} (have {', '.join(shards)})")
    ctx = engine.setup_distributed(device)
    model = engine.wrap_model(_model_for(cfg), ctx)
    engine.load_checkpoint(ck, model=model, restore_rng=False, map_location=ctx.device)
    ds = PoseCropDataset([shards[s] for s in subjects], cube_mm=cfg.cube_mm)
    pr = predict(model, ds, ctx)
    net = PoseMetrics()
    net.update(pr["pred_mm"], pr["gt_mm"])
    res = {"checkpoint": str(ck), "epoch": int(payload["epoch"]), "subjects": subjects, "network": net.compute()}
    train_names = [s for s in shards if s not in cfg.test_subjects] if not cfg.train_subjects \
        else list(cfg.train_subjects)
    train_names = [s for s in train_names if s in shards]
    lines = [f"{ck} (epoch {res['epoch']}) on {','.join(subjects)}: network {net}"]
    if train_names:
        tr = PoseCropDataset([shards[s] for s in train_names], cube_mm=cfg.cube_mm)
        base = MeanPose.fit(tr.joints_mm(), tr.coms_mm(), cfg.cube_mm)
        bl = PoseMetrics()
        bl.update(base.predict(pr["com_mm"], pr["cube_mm"]), pr["gt_mm"])
        res["baseline"] = bl.compute()
        lines.append(f"mean-pose baseline: {bl}")
    res["text"] = "\n".join(lines)
    return res
