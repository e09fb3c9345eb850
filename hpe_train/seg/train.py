"""HandSeg training (thesis §3.3.1): Adam lr 2e-4, betas (0.5, 0.999), batch 32, per-pixel
cross-entropy, paired augmentation, validation on held-out recordings every epoch.

Run directory layout::

    RUN/config.json     the resolved configuration (also inside every checkpoint)
    RUN/last.pt         checkpoint after the latest completed epoch (resume from it)
    RUN/best.pt         checkpoint with the best validation macro hand F1 (or last, without val)
    RUN/metrics.csv     long format: step (= completed epochs), split, name, value
    RUN/metrics.jsonl   one JSON object per (epoch, split)
    RUN/summary.json    written when training finishes

Single process on CUDA (with AMP) or CPU, or DistributedDataParallel under ``torchrun``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from glovelabel.atomic import write_json
from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M
from glovelabel.errors import ConfigError, TrainingError
from hpe_train import __version__, engine
from hpe_train.models.registry import create_model, get_entry
from hpe_train.seg.augment import AugmentParams
from hpe_train.seg.dataset import DEFAULT_SIZE, SegDataset, open_shards, select_frames, split_by_recording
from hpe_train.seg.metrics import SegConfusion


@dataclass(frozen=True)
class TrainConfig:
    """Everything a HandSeg training run depends on (stored in config.json and checkpoints)."""

    data: tuple[str, ...]
    out: str
    model: str = "handseg-8"
    epochs: int = 30
    batch_size: int = 32
    lr: float = 2e-4
    betas: tuple[float, float] = (0.5, 0.999)
    val_recordings: tuple[str, ...] = ()
    val_fraction: float = 0.2
    include_unreviewed: bool = False
    augment: bool = True
    workers: int = 2
    seed: int = 0
    device: str = "auto"
    size: tuple[int, int] = DEFAULT_SIZE  # (width, height) pixels fed to the network
    depth_range_m: tuple[float, float] = (DEPTH_MIN_M, DEPTH_MAX_M)
    depth_resize: str = "nearest"
    cache: bool = False  # keep resized frames in memory (with workers=0)
    lr_schedule: str = "constant"  # "constant" (thesis) or "cosine" (decay to 0 over the epochs)
    class_weights: str = "none"  # "none", "auto" (inverse sqrt pixel frequency) or "w0,w1,w2"
    crop: tuple[int, int] | None = None  # (W, H) training windows (augment_crop); None = whole frames
    ema: float = 0.0  # decay per step of an exponential moving average of the weights (0 = off)
    augment_params: AugmentParams = field(default_factory=AugmentParams)
    allow_incomplete: bool = False  # train on a shard set that is not complete (an unfinished ingest)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["augment_params"] = self.augment_params.to_dict()
        d = json.loads(json.dumps(d))  # tuples -> lists: JSON-like, loadable with weights_only
        d["tool_version"] = __version__
        return d


def _check_config(cfg: TrainConfig) -> None:
    if cfg.epochs < 1 or cfg.batch_size < 1 or cfg.workers < 0:
        raise ConfigError("--epochs and --batch-size must be >= 1 and --workers >= 0")
    if not 0 <= cfg.val_fraction < 1:
        raise ConfigError(f"--val-fraction must be in [0, 1), got {cfg.val_fraction}")
    if not cfg.lr > 0:
        raise ConfigError(f"--lr must be positive, got {cfg.lr}")
    parse_class_weights(cfg.class_weights)
    if not 0 <= cfg.ema < 1:
        raise ConfigError(f"--ema must be in [0, 1) (0 = off), got {cfg.ema}")
    if cfg.lr_schedule not in ("constant", "cosine"):
        raise ConfigError(f"--lr-schedule must be constant or cosine, got {cfg.lr_schedule!r}")
    w, h = cfg.size
    if w % 16 or h % 16:
        raise ConfigError(f"network input size {w}x{h} must be a multiple of 16 in both directions")
    if cfg.crop is not None:
        cw, ch = cfg.crop
        if cw % 16 or ch % 16 or cw > w or ch > h:
            raise ConfigError(f"--crop {cw}x{ch} must be multiples of 16 and fit in the {w}x{h} input")


def parse_class_weights(text: str) -> tuple[float, float, float] | str | None:
    """``"none"`` -> None, ``"auto"`` -> "auto", ``"1,5,5"`` -> (1.0, 5.0, 5.0); ConfigError otherwise."""
    t = text.strip().lower()
    if t in ("none", "auto"):
        return None if t == "none" else "auto"
    try:
        w = tuple(float(v) for v in t.split(","))
    except ValueError:
        w = ()
    if len(w) != 3 or not all(v > 0 for v in w):
        raise ConfigError(f"--class-weights must be none, auto or three positive numbers like 1,5,5; got {text!r}")
    return w


def auto_class_weights(ds: SegDataset, max_frames: int = 200) -> tuple[float, float, float]:
    """Inverse square-root pixel frequency of each class over up to ``max_frames`` evenly spaced
    training frames (un-augmented; with ``ds.crop``, the windows training sees, which hold
    more hand), scaled so background has weight 1. The square root tempers the ~30x imbalance
    of hand pixels so precision is not traded away wholesale for recall."""
    idx = np.linspace(0, len(ds) - 1, min(max_frames, len(ds))).round().astype(int)
    counts = np.zeros(3, np.int64)
    for k in idx:
        lab = ds[int(k)][1].numpy() if ds.crop is not None else ds.raw(int(k))[1]
        counts += np.bincount(lab.ravel(), minlength=3)[:3]
    freq = np.maximum(counts, 1) / counts.sum()
    w = 1.0 / np.sqrt(freq)
    return tuple(float(v) for v in (w / w[0]))


def _prepare_run_dir(cfg: TrainConfig, resume: bool, force: bool) -> Path:
    out = Path(cfg.out)
    last = out / "last.pt"
    if resume:
        if not last.is_file():
            raise TrainingError(f"{last}: nothing to resume (no last.pt in the run directory)")
    elif last.exists() and not force:
        raise TrainingError(f"{out}: run directory already holds a checkpoint; pass --resume to continue it "
                            "or --force to start over")
    out.mkdir(parents=True, exist_ok=True)
    return out


def build_datasets(cfg: TrainConfig):
    """Open the shards, pick frames, split by recording; returns (shards, train_ds, val_ds|None, split)."""
    shards = open_shards(cfg.data, cfg.allow_incomplete)
    split = split_by_recording(shards, cfg.val_recordings, cfg.val_fraction, cfg.seed)
    train_refs = select_frames(shards, cfg.include_unreviewed, split.train)
    train_ds = SegDataset(shards, train_refs, cfg.size, cfg.augment_params if cfg.augment else None, cfg.seed,
                          cfg.depth_range_m, cfg.depth_resize, cache=cfg.cache, crop=cfg.crop)
    val_ds = None
    if split.val:
        val_refs = select_frames(shards, cfg.include_unreviewed, split.val)
        val_ds = SegDataset(shards, val_refs, cfg.size, None, cfg.seed, cfg.depth_range_m, cfg.depth_resize,
                            cache=cfg.cache)
    return shards, train_ds, val_ds, split


@torch.no_grad()
def validate(model: nn.Module, ds: SegDataset, ctx: engine.DistContext, batch_size: int, workers: int):
    """Global confusion matrix over ``ds`` (each rank takes every world_size-th frame, matrices
    summed over ranks, so no frame is counted twice); returns SegScores."""
    from torch.utils.data import DataLoader, Subset

    part = Subset(ds, range(ctx.rank, len(ds), ctx.world_size))
    loader = DataLoader(part, batch_size=batch_size, shuffle=False, num_workers=workers)
    was = model.training
    model.eval()
    conf = SegConfusion()
    for x, y in loader:
        with engine.autocast(ctx):
            logits = model(x.to(ctx.device, non_blocking=True))
        conf.update(logits.argmax(1), y)
    model.train(was)
    m = conf.matrix.to(torch.float64)  # float64: Gloo reduces it on every build
    engine.all_reduce_sum(m, ctx)
    conf.matrix = m.round().to(torch.int64)
    return conf.compute()


def train(cfg: TrainConfig, *, resume: bool = False, force: bool = False, progress: bool = True) -> dict:
    """Train HandSeg per ``cfg``; returns the summary dict (also written to RUN/summary.json).

    Raises TrainingError / InputError / ShardError / ConfigError for anything the user can fix;
    a NaN loss (on any rank) stops training with last.pt and best.pt left as they were."""
    _check_config(cfg)
    if get_entry(cfg.model).task != "seg":
        raise ConfigError(f"model {cfg.model!r} is not a segmentation model")
    with engine.distributed(cfg.device) as ctx:
        return _train(cfg, ctx, resume, force, progress)


def _train(cfg: TrainConfig, ctx: engine.DistContext, resume: bool, force: bool, progress: bool) -> dict:
    out = _prepare_run_dir(cfg, resume, force) if ctx.is_main else Path(cfg.out)
    engine.barrier(ctx)
    shards, train_ds, val_ds, split = build_datasets(cfg)
    engine.seed_everything(cfg.seed)
    state = _make_state(cfg, ctx)
    config, weights = _run_config(cfg, ctx, train_ds, val_ds)
    ckpt = engine.Checkpointer(out, config, is_main=ctx.is_main)
    start, best = _resume(cfg, state, ckpt, ctx) if resume else (0, None)
    if ctx.is_main:
        write_json(out / "config.json", config)
    log = engine.MetricLogger(out, enabled=ctx.is_main, resume_step=start if resume else None)
    loader = engine.make_loader(train_ds, cfg.batch_size, shuffle=True, ctx=ctx, workers=cfg.workers,
                                seed=cfg.seed, drop_last=len(train_ds) >= cfg.batch_size * ctx.world_size)
    t_run = time.perf_counter()
    with _Bar(progress and ctx.is_main, cfg.epochs, start, len(loader)) as bar:
        best = engine.fit(_task(cfg, ctx, val_ds, weights), state, loader, ctx, epochs=cfg.epochs, start=start,
                          checkpointer=ckpt, logger=log, progress=bar, best=best)
    summary = {"run_dir": str(out), "model": cfg.model, "epochs": cfg.epochs, "resumed_from": start if resume else None,
               "wall_s": time.perf_counter() - t_run, "best": best, "train_data": config["train_data"],
               "val_data": config["val_data"], "val_recordings": list(split.val_recordings),
               "device": str(ctx.device), "world_size": ctx.world_size, "tool_version": __version__,
               "is_main": ctx.is_main}
    if ctx.is_main:
        write_json(out / "summary.json", summary)
        log.close()
    return summary


def _make_state(cfg: TrainConfig, ctx: engine.DistContext) -> engine.TrainState:
    model = engine.wrap_model(create_model(cfg.model), ctx)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=tuple(cfg.betas))
    scaler = engine.make_scaler(ctx)
    # Stepped once per epoch; its state travels in the checkpoint, so resume keeps the curve.
    sched = (torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs) if cfg.lr_schedule == "cosine"
             else None)
    # --ema: beyond the thesis; checkpoints then hold the averaged weights (see engine.Checkpointer).
    ema = engine.make_ema(model, cfg.ema) if cfg.ema > 0 else None
    return engine.TrainState(model, opt, sched, scaler, ema)


def _run_config(cfg: TrainConfig, ctx: engine.DistContext, train_ds: SegDataset, val_ds: SegDataset | None):
    """The config stored in config.json and the checkpoints, and the class weights used (or None)."""
    config = cfg.to_dict()
    config["train_data"] = train_ds.describe()
    config["val_data"] = val_ds.describe() if val_ds is not None else None
    config["world_size"] = ctx.world_size
    weights = parse_class_weights(cfg.class_weights)
    if weights == "auto":
        weights = auto_class_weights(train_ds)
    config["class_weights_used"] = list(weights) if weights else None
    return config, weights


def _resume(cfg: TrainConfig, state: engine.TrainState, ckpt: engine.Checkpointer,
            ctx: engine.DistContext) -> tuple[int, dict | None]:
    ck = ckpt.resume(state, map_location=ctx.device)
    if ck["config"].get("model") != cfg.model:
        raise TrainingError(f"{ckpt.last}: run was trained as {ck['config'].get('model')!r}, not {cfg.model!r}")
    start = int(ck["epoch"])
    if start >= cfg.epochs:
        raise TrainingError(f"{ckpt.last}: already trained {start} epochs; pass a larger --epochs")
    return start, ck.get("best")


def _task(cfg: TrainConfig, ctx: engine.DistContext, val_ds: SegDataset | None, weights) -> engine.Task:
    """Per-pixel cross-entropy, validation hand F1 (best.pt) or, without validation data, -loss."""
    loss_fn = nn.CrossEntropyLoss(weight=torch.tensor(weights, device=ctx.device) if weights else None)

    def loss(model: nn.Module, batch) -> tuple[torch.Tensor, int]:
        x, y = (t.to(ctx.device, non_blocking=True) for t in batch)
        with engine.autocast(ctx):
            return loss_fn(model(x), y), len(x)

    def evaluate(model: nn.Module) -> dict:
        return {"val": validate(model, val_ds, ctx, cfg.batch_size, cfg.workers).flat() if val_ds is not None
                else {}}

    def best(metrics: dict) -> dict:
        if metrics["val"]:
            return {"score": metrics["val"]["hand_f1"], "criterion": "val hand_f1", **metrics["val"]}
        return {"score": -metrics["train"]["loss"], "criterion": "-train loss"}

    def train_metrics(s: engine.EpochStats) -> dict:
        return {"loss": s.loss, "seconds": s.seconds, "samples_per_s": s.samples / s.seconds, "lr": s.lr}

    return engine.Task(loss=loss, evaluate=evaluate, train_metrics=train_metrics, best=best)


class _Bar(engine.Progress):
    """The progress bar, with a line per epoch: train loss and validation hand F1."""

    def summary(self, epoch: int, metrics: dict) -> str:
        f1 = metrics["val"].get("hand_f1")
        f1s = f"  val hand F1 {f1:.4f}" if f1 is not None else ""
        return f"epoch {epoch + 1}/{self.epochs}: train loss {metrics['train']['loss']:.4f}{f1s}"
