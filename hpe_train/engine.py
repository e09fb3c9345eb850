"""The training engine shared by segmentation and pose training.

It covers what every trainer here needs and nothing model-specific:

* process setup: single process, or PyTorch DistributedDataParallel under ``torchrun``
  (NCCL on CUDA, Gloo on CPU);
* data loaders whose shuffling depends only on ``(seed, epoch)`` (a DistributedSampler is used
  even in one process), so ``--resume`` reproduces the uninterrupted run exactly;
* CUDA mixed precision (autocast + GradScaler), a no-op on CPU;
* atomic checkpoints carrying model, optimiser, scheduler, scaler, epoch, config, metrics and
  the Python / NumPy / torch (/ CUDA) RNG states, loaded with ``weights_only=True``; a
  :class:`Checkpointer` writes ``last.pt`` / ``best.pt`` of a run and resumes from ``last.pt``;
* a weight EMA (:func:`make_ema`, ``torch.optim.swa_utils.AveragedModel``);
* a metric logger (CSV + JSON lines, TensorBoard when installed), a NaN guard that stops every
  rank together (:func:`check_finite_all`) and a progress bar (:class:`Progress`);
* ONE training loop: :func:`train_one_epoch` for an epoch, :func:`fit` for a run, both driven
  by a :class:`Task` (the task's loss, evaluation and metric names).

Typical use (``seg/train.py`` and ``pose/train.py`` do this)::

    with distributed(device) as ctx:                 # torchrun env -> DDP, cleaned up on exit
        model = wrap_model(model, ctx)
        state = TrainState(model, optimizer, scheduler, make_scaler(ctx))
        ckpt = Checkpointer(run_dir, config, is_main=ctx.is_main)
        start = int(ckpt.resume(state, ctx.device)["epoch"]) if resuming else 0
        loader = make_loader(ds, 32, shuffle=True, ctx=ctx, workers=2, seed=seed)
        task = Task(loss=lambda model, batch: (loss, batch_size), evaluate=lambda model: {"val": {...}})
        with Progress(ctx.is_main, epochs, start, len(loader)) as bar:
            best = fit(task, state, loader, ctx, epochs=epochs, start=start, checkpointer=ckpt,
                       logger=MetricLogger(run_dir, enabled=ctx.is_main), progress=bar)
"""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import io
import json
import os
import platform
import random
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
from torch import nn

from glovelabel.atomic import atomic_path, write_text
from glovelabel.errors import TrainingError, os_error_reason
from hpe_train import __version__
from hpe_train.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, read_checkpoint

GradScaler = torch.amp.GradScaler


@dataclass(frozen=True)
class DistContext:
    """Where this process runs: its rank among ``world_size`` processes and its device."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    is_main: bool
    backend: str | None  # None when not distributed


def _pick_device(device: str, local_rank: int) -> torch.device:
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise TrainingError(f"device {device!r} requested but CUDA is not available (use --device cpu)")
        if device == "cuda":
            device = f"cuda:{local_rank}"
    elif device != "cpu":
        raise TrainingError(f"unknown device {device!r}; use auto, cpu, cuda or cuda:N")
    return torch.device(device)


def setup_distributed(device: str = "auto") -> DistContext:
    """Read torchrun's RANK / WORLD_SIZE / LOCAL_RANK and join the process group (NCCL on CUDA,
    Gloo on CPU); without them (or with WORLD_SIZE=1) run as a single process.
    ``device``: "auto" (CUDA when present, else CPU), "cpu", "cuda" or "cuda:N"."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev = _pick_device(device, local_rank)
    if world <= 1:
        return DistContext(0, 1, 0, dev, True, None)
    import torch.distributed as dist

    backend = "nccl" if dev.type == "cuda" else "gloo"
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, rank=rank, world_size=world)
    return DistContext(rank, world, local_rank, dev, rank == 0, backend)


def cleanup_distributed(ctx: DistContext) -> None:
    """Leave the process group (no-op for a single process).

    Drop every reference to DDP-wrapped models first: a DDP reducer still alive when the
    interpreter exits makes gloo abort the process ("terminate called without an active
    exception", exit -6) in about one run in four, even after destroy_process_group.
    """
    if ctx.world_size > 1:
        import gc

        import torch.distributed as dist

        if dist.is_initialized():
            gc.collect()  # DDP objects sit in reference cycles: free the unreachable ones now
            dist.barrier()  # no rank tears down its gloo pairs while another still uses them
            dist.destroy_process_group()


@contextlib.contextmanager
def distributed(device: str = "auto") -> Iterator[DistContext]:
    """``with distributed(device) as ctx:`` :func:`setup_distributed` on entry and
    :func:`cleanup_distributed` on exit, also when training raised (e.g. a NaN loss on every
    rank). Before cleaning up after an error it drops the local variables of the frames the
    error passed through, so no DDP model stays alive in the traceback (see cleanup_distributed)."""
    ctx = setup_distributed(device)
    try:
        yield ctx
    except BaseException as e:
        traceback.clear_frames(e.__traceback__)
        raise
    finally:
        cleanup_distributed(ctx)


def barrier(ctx: DistContext) -> None:
    """Wait for every rank (no-op for a single process)."""
    if ctx.world_size > 1:
        import torch.distributed as dist

        dist.barrier()


def all_reduce_sum(t: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Sum ``t`` over all ranks (in place on ``t``; returned for convenience)."""
    if ctx.world_size > 1:
        import torch.distributed as dist

        # Gloo cannot reduce every integer dtype on every build; int64 and float64 are safe.
        if ctx.backend == "nccl" and t.device.type != "cuda":
            # NCCL reduces CUDA tensors only; the trainers' small statistics live on the CPU.
            on_dev = t.to(ctx.device)
            dist.all_reduce(on_dev, op=dist.ReduceOp.SUM)
            t.copy_(on_dev.cpu())
        else:
            dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t


def broadcast_object(obj: Any, ctx: DistContext) -> Any:
    """Rank 0's ``obj`` on every rank (e.g. a stop decision)."""
    if ctx.world_size <= 1:
        return obj
    import torch.distributed as dist

    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def unwrap(model: nn.Module) -> nn.Module:
    """The plain module inside a DistributedDataParallel wrapper (or ``model`` itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def wrap_model(model: nn.Module, ctx: DistContext, sync_bn: bool = False) -> nn.Module:
    """Move ``model`` to ``ctx.device``; wrap it in DistributedDataParallel when
    ``world_size > 1`` (``sync_bn`` converts BatchNorm to SyncBatchNorm first)."""
    model = model.to(ctx.device)
    if ctx.world_size <= 1:
        return model
    if sync_bn:
        model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids)


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _worker_init(worker_id: int) -> None:
    # torch gives each worker a distinct base seed derived from the loader's generator; NumPy and
    # Python are re-seeded from it so forked workers do not share the parent's RNG streams.
    s = torch.initial_seed() % 2**32
    np.random.seed(s)
    random.seed(s)


def make_loader(dataset, batch_size: int, *, shuffle: bool, ctx: DistContext, workers: int, seed: int,
                drop_last: bool = False) -> torch.utils.data.DataLoader:
    """A DataLoader whose order depends only on ``(seed, epoch)``; call :func:`set_epoch`
    before each epoch. With ``world_size > 1`` each rank gets its own shard of the samples
    (DistributedSampler pads the last one by repeating samples)."""
    from torch.utils.data import DataLoader
    from torch.utils.data.distributed import DistributedSampler

    sampler = DistributedSampler(dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=shuffle,
                                 seed=seed, drop_last=drop_last)
    g = torch.Generator()
    g.manual_seed(seed + 7919 * ctx.rank)
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=workers,
                      worker_init_fn=_worker_init if workers > 0 else None, generator=g,
                      drop_last=drop_last, pin_memory=ctx.device.type == "cuda",
                      persistent_workers=False)


def set_epoch(loader: torch.utils.data.DataLoader, epoch: int) -> None:
    """Tell the loader's sampler (and its dataset, if it has ``set_epoch``) the epoch number,
    so shuffling and per-sample augmentation are functions of (seed, epoch, index)."""
    if hasattr(loader.sampler, "set_epoch"):
        loader.sampler.set_epoch(epoch)
    if hasattr(loader.dataset, "set_epoch"):
        loader.dataset.set_epoch(epoch)


def amp_enabled(ctx: DistContext) -> bool:
    """Mixed precision is used on CUDA only."""
    return ctx.device.type == "cuda"


def autocast(ctx: DistContext):
    """CUDA float16 autocast context; a no-op context on CPU."""
    if amp_enabled(ctx):
        return torch.autocast("cuda", dtype=torch.float16)
    return contextlib.nullcontext()


def make_scaler(ctx: DistContext) -> torch.amp.GradScaler:
    """A GradScaler that is active on CUDA and a pass-through on CPU."""
    return GradScaler(ctx.device.type, enabled=amp_enabled(ctx))


# --- checkpoints ---------------------------------------------------------------------------

def _rng_state() -> dict:
    # Stored as tensors and plain lists so the checkpoint loads with weights_only=True.
    name, keys, pos, has_gauss, cached = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    state = {
        "python": [py_version, list(py_state), py_gauss],
        "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    v, s, g = state["python"]
    random.setstate((v, tuple(s), g))
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | os.PathLike, *, model: nn.Module, optimizer: torch.optim.Optimizer | None,
                    scheduler=None, scaler: torch.amp.GradScaler | None = None, epoch: int, config: dict,
                    metrics: dict, best: dict | None = None, extra: dict | None = None) -> None:
    """Atomically write a checkpoint (temp file + rename: a kill leaves the previous one).

    ``epoch`` is the number of *completed* epochs; ``config`` must be JSON-like (str, int,
    float, bool, lists, dicts) and should hold everything needed to rebuild the model and data
    pipeline; ``extra`` adds more top-level entries (tensors allowed, e.g. a second state dict).
    Call it on the main rank only."""
    payload = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "tool_version": __version__,
        "torch_version": str(torch.__version__),
        "python_version": platform.python_version(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "epoch": int(epoch),
        "config": config,
        "metrics": metrics,
        "best": best,
        "model_state": unwrap(model).state_dict(),
        "optimizer_state": optimizer.state_dict() if optimizer is not None else None,
        "scheduler_state": scheduler.state_dict() if scheduler is not None else None,
        "scaler_state": scaler.state_dict() if scaler is not None else None,
        "rng": _rng_state(),
        **(extra or {}),
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    try:
        with atomic_path(path) as tmp:
            tmp.write_bytes(buf.getvalue())
    except OSError as e:
        # atomic_path removed its temporary file; the previous checkpoint (if any) is untouched
        raise TrainingError(f"{path}: cannot write the checkpoint ({os_error_reason(e)}); the previous one, "
                            "if any, is unchanged") from None


def load_checkpoint(path: str | os.PathLike, *, model: nn.Module | None = None,
                    optimizer: torch.optim.Optimizer | None = None, scheduler=None,
                    scaler: torch.amp.GradScaler | None = None, map_location="cpu",
                    restore_rng: bool = True) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`, load the given objects from it and
    (by default) restore the RNG states; return the whole payload dict.

    Raises TrainingError naming the file when it is missing, not a checkpoint, or saved for a
    different model (missing / unexpected keys or shape mismatch)."""
    path = Path(path)
    payload = read_checkpoint(path, map_location=map_location)
    if model is not None:
        try:
            unwrap(model).load_state_dict(payload["model_state"], strict=True)
        except RuntimeError as e:
            detail = " ".join(str(e).split())[:300]
            raise TrainingError(f"{path}: checkpoint does not match the model "
                                f"(saved config model={payload.get('config', {}).get('model')!r}): {detail}") from None
    try:
        if optimizer is not None and payload.get("optimizer_state") is not None:
            optimizer.load_state_dict(payload["optimizer_state"])
        if scheduler is not None and payload.get("scheduler_state") is not None:
            scheduler.load_state_dict(payload["scheduler_state"])
        if scaler is not None and payload.get("scaler_state"):
            scaler.load_state_dict(payload["scaler_state"])
    except (ValueError, KeyError, RuntimeError) as e:
        raise TrainingError(f"{path}: optimiser / scheduler state does not match: {' '.join(str(e).split())[:200]}") \
            from None
    if restore_rng and payload.get("rng"):
        _set_rng_state(payload["rng"])
    return payload


# --- logging -------------------------------------------------------------------------------

class MetricLogger:
    """Append metrics to ``run_dir/metrics.jsonl`` (one object per call) and
    ``run_dir/metrics.csv`` (long format: step, split, name, value), plus TensorBoard events
    under ``run_dir/tb`` when ``torch.utils.tensorboard`` and tensorboard are importable.

    ``resume_step``: when resuming, pass the checkpoint's ``epoch`` (completed epochs); rows with
    ``step > resume_step`` (written after that checkpoint) are dropped so the log matches the
    restored state. Log epoch-level rows at step = completed epochs (1-based) for this to hold."""

    def __init__(self, run_dir: str | os.PathLike, enabled: bool = True, resume_step: int | None = None):
        self.run_dir = Path(run_dir)
        self.enabled = enabled
        self._tb = None
        if not enabled:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.jsonl = self.run_dir / "metrics.jsonl"
        self.csv = self.run_dir / "metrics.csv"
        if resume_step is None:
            for p in (self.jsonl, self.csv):
                p.unlink(missing_ok=True)
        else:
            self._truncate(resume_step)
        if not self.csv.exists():
            self.csv.write_text("step,split,name,value\n")
        try:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / "tb"))
        except Exception:  # tensorboard not installed: CSV/JSON only
            self._tb = None

    def _truncate(self, resume_step: int) -> None:
        rows = self.read(self.run_dir)
        keep = [r for r in rows if int(r["step"]) <= resume_step]
        write_text(self.jsonl, "".join(json.dumps(r) + "\n" for r in keep))
        out = io.StringIO()
        w = csv.writer(out)
        w.writerow(["step", "split", "name", "value"])
        for r in keep:
            for k, v in r.items():
                if k not in ("step", "split", "time") and isinstance(v, (int, float)):
                    w.writerow([r["step"], r["split"], k, v])
        write_text(self.csv, out.getvalue())

    def log(self, step: int, split: str, metrics: dict) -> None:
        """Record scalar ``metrics`` (non-numbers go to JSON only) of ``split`` at ``step``."""
        if not self.enabled:
            return
        row = {"step": int(step), "split": split, "time": _dt.datetime.now(_dt.timezone.utc).isoformat(),
               **{k: (float(v) if isinstance(v, (int, float, np.floating, np.integer)) else v)
                  for k, v in metrics.items()}}
        with open(self.jsonl, "a") as f:
            f.write(json.dumps(row, default=str) + "\n")
        with open(self.csv, "a", newline="") as f:
            w = csv.writer(f)
            for k, v in row.items():
                if k not in ("step", "split", "time") and isinstance(v, float):
                    w.writerow([step, split, k, v])
        if self._tb is not None:
            for k, v in row.items():
                if k not in ("step", "split", "time") and isinstance(v, float):
                    self._tb.add_scalar(f"{split}/{k}", v, step)
            self._tb.flush()

    @staticmethod
    def read(run_dir: str | os.PathLike) -> list[dict]:
        """All rows of ``run_dir/metrics.jsonl`` (empty when there is none)."""
        p = Path(run_dir) / "metrics.jsonl"
        if not p.exists():
            return []
        return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()


_NAN_ADVICE = "training stopped and the last good checkpoint was kept (check the data or lower the learning rate)"


def check_finite(loss: torch.Tensor, where: str) -> None:
    """Raise TrainingError("NaN loss at <where>: ...") when ``loss`` is NaN or infinite."""
    if not bool(torch.isfinite(loss.detach()).all()):
        raise TrainingError(f"NaN loss at {where}: loss is {loss.detach().float().flatten()[0].item()}; "
                            + _NAN_ADVICE)


def check_finite_all(loss: torch.Tensor, ctx: DistContext, where: str) -> None:
    """:func:`check_finite` that stops every rank together: under DDP a rank that raised alone
    would leave the others waiting forever in the next gradient all-reduce. The ranks sum a
    "not finite" flag, so all of them raise the same TrainingError at the same step."""
    if ctx.world_size <= 1:
        check_finite(loss, where)
        return
    flag = torch.tensor([0.0 if bool(torch.isfinite(loss.detach()).all()) else 1.0], dtype=torch.float64)
    bad = int(all_reduce_sum(flag, ctx).item())
    if bad:
        raise TrainingError(f"NaN loss at {where} (on {bad} of {ctx.world_size} ranks): {_NAN_ADVICE}")


# --- progress ------------------------------------------------------------------------------

class Progress:
    """A rich progress bar over every batch of epochs ``start..epochs-1`` (``steps`` batches
    each); a no-op when not ``enabled`` (pass ``progress and ctx.is_main``: other ranks stay
    silent). Rich does not animate the bar when the output is not a terminal.

    :func:`fit` calls :meth:`step` after every batch and :meth:`epoch_done` after each epoch's
    checkpoints; subclasses override :meth:`summary` for a line per epoch above the bar."""

    def __init__(self, enabled: bool, epochs: int, start: int, steps: int):
        self.enabled, self.epochs, self.start, self.steps = enabled, epochs, start, steps
        self.prog = None

    def __enter__(self) -> "Progress":
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, \
                TimeRemainingColumn
            from rich.progress import Progress as RichProgress

            self.prog = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[info]}"))
            self.prog.__enter__()
            self.task = self.prog.add_task("train", total=(self.epochs - self.start) * self.steps, info="")
        return self

    def step(self, epoch: int, loss: float) -> None:
        """One batch of ``epoch`` (0-based) done with mean loss ``loss``."""
        if self.prog:
            self.prog.update(self.task, advance=1, description=f"epoch {epoch + 1}/{self.epochs}",
                             info=f"loss {loss:.4f}")

    def epoch_done(self, epoch: int, metrics: dict) -> None:
        """Epoch ``epoch`` (0-based) finished with ``metrics`` ({split: {name: value}})."""
        line = self.summary(epoch, metrics) if self.prog else None
        if line:
            self.prog.console.print(line)

    def summary(self, epoch: int, metrics: dict) -> str | None:
        """The line printed for a finished epoch (None: nothing)."""
        return None

    def __exit__(self, *exc) -> None:
        if self.prog:
            self.prog.__exit__(*exc)


# --- weight averaging ----------------------------------------------------------------------

def ema_multi_avg_fn(decay: float) -> Callable:
    """``multi_avg_fn`` for ``AveragedModel``: after optimiser step ``t`` (= ``num_averaged``
    with :func:`make_ema`) ``ema = d * ema + (1 - d) * current`` with the usual warm-up
    ``d = min(decay, (1 + t) / (10 + t))``, so the first steps do not freeze the random start;
    tensors that are not floating point (BatchNorm's ``num_batches_tracked``) are copied."""

    @torch.no_grad()
    def update(averaged: list[torch.Tensor], current: list[torch.Tensor], num_averaged) -> None:
        if averaged[0].dtype.is_floating_point:
            t = int(num_averaged)
            d = min(decay, (1 + t) / (10 + t))
            torch._foreach_lerp_(averaged, current, 1.0 - d)
        else:
            for a, c in zip(averaged, current, strict=True):
                a.copy_(c)

    return update


def make_ema(model: nn.Module, decay: float) -> "torch.optim.swa_utils.AveragedModel":
    """An exponential moving average of ``model``'s parameters AND buffers (BatchNorm running
    statistics averaged too: ``use_buffers=True``), per :func:`ema_multi_avg_fn`.

    Call ``ema.update_parameters(unwrap(model))`` after every optimiser step (:func:`train_one_epoch`
    does); ``ema.module`` is the averaged network. ``n_averaged`` starts at 1 (the starting weights
    are the first "average"), so optimiser steps averaged = ``n_averaged - 1`` (:func:`ema_steps`)."""
    from torch.optim.swa_utils import AveragedModel

    net = unwrap(model)
    ema = AveragedModel(net, multi_avg_fn=ema_multi_avg_fn(float(decay)), use_buffers=True)
    ema.update_parameters(net)  # n_averaged 0 -> 1 copies the weights it already holds
    ema.module.requires_grad_(False)
    return ema


def ema_steps(ema) -> int:
    """Optimiser steps averaged into ``ema`` (the checkpoints' ``ema_steps``)."""
    return int(ema.n_averaged) - 1


def set_ema_steps(ema, steps: int) -> None:
    ema.n_averaged.fill_(int(steps) + 1)


@dataclass
class TrainState:
    """What a run trains and checkpoints: the (maybe DDP-wrapped) model, its optimiser, optional
    scheduler (stepped once per epoch), GradScaler and EMA (:func:`make_ema`)."""

    model: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: Any = None
    scaler: torch.amp.GradScaler | None = None
    ema: Any = None

    @property
    def eval_model(self) -> nn.Module:
        """What validation, the checkpoints' ``model_state``, eval and export use: the averaged
        weights with an EMA, else the trained model."""
        return self.ema.module if self.ema is not None else self.model


class Checkpointer:
    """A run's checkpoints: ``RUN/last.pt`` after every epoch and ``RUN/best.pt`` whenever the
    score improved (``keep_best``), written atomically by the main rank (temp file + rename: a
    kill leaves the previous file), each carrying ``config``.

    With an EMA, ``model_state`` holds the averaged weights (what eval and export load) and
    ``train_model_state`` + ``ema_steps`` the optimiser's own weights and the EMA's step count,
    for an exact resume. Checkpoints written before the EMA was an ``AveragedModel`` have the
    same keys and resume the same way."""

    def __init__(self, run_dir: str | os.PathLike, config: dict, *, is_main: bool = True, keep_best: bool = True):
        self.run_dir, self.config, self.is_main, self.keep_best = Path(run_dir), config, is_main, keep_best

    @property
    def last(self) -> Path:
        return self.run_dir / "last.pt"

    def save(self, state: TrainState, epoch: int, metrics: dict, best: dict | None = None,
             improved: bool = False) -> None:
        """Write last.pt (and best.pt when ``improved``) after ``epoch`` completed epochs; no-op
        off the main rank."""
        if not self.is_main:
            return
        extra = None
        if state.ema is not None:
            extra = {"train_model_state": unwrap(state.model).state_dict(), "ema_steps": ema_steps(state.ema)}
        names = ["last.pt"] + (["best.pt"] if improved and self.keep_best else [])
        for name in names:
            save_checkpoint(self.run_dir / name, model=state.eval_model, optimizer=state.optimizer,
                            scheduler=state.scheduler, scaler=state.scaler, epoch=epoch, config=self.config,
                            metrics=metrics, best=best, extra=extra)

    def resume(self, state: TrainState, map_location="cpu") -> dict:
        """Load last.pt into ``state`` (and restore the RNG states); returns its payload."""
        ck = load_checkpoint(self.last, model=state.eval_model, optimizer=state.optimizer,
                             scheduler=state.scheduler, scaler=state.scaler, map_location=map_location)
        if state.ema is not None:
            if "train_model_state" not in ck:
                raise TrainingError(f"{self.last}: run was trained without --ema; resume it without --ema")
            unwrap(state.model).load_state_dict(ck["train_model_state"])
            set_ema_steps(state.ema, int(ck.get("ema_steps", 0)))
        return ck


# --- the training loop ---------------------------------------------------------------------

@dataclass(frozen=True)
class EpochStats:
    """One epoch of training over all ranks: mean loss per sample, samples seen, wall seconds,
    the learning rate the epoch used and the one after the scheduler's step (the next epoch's)."""

    loss: float
    samples: int
    seconds: float
    lr: float
    lr_next: float


LossFn = Callable[[nn.Module, Any], "tuple[torch.Tensor, int]"]


def train_one_epoch(model: nn.Module, loss_fn: LossFn, loader, optimizer: torch.optim.Optimizer,
                    ctx: DistContext, epoch: int, *, scaler: torch.amp.GradScaler | None = None, ema=None,
                    progress: Progress | None = None) -> EpochStats:
    """Train ``model`` for one pass over ``loader``; ``epoch`` is 0-based (messages say epoch + 1).

    ``loss_fn(model, batch) -> (mean loss, samples in the batch)`` moves the batch to the device
    and runs the forward pass (under :func:`autocast` where it wants mixed precision). A NaN
    loss on any rank stops all ranks (:func:`check_finite_all`) before the optimiser step. The
    returned ``lr_next`` is the current lr (the caller steps the scheduler)."""
    scaler = scaler or GradScaler("cpu", enabled=False)
    model.train()
    lr = optimizer.param_groups[0]["lr"]
    t0 = time.perf_counter()
    total, seen = 0.0, 0
    for step, batch in enumerate(loader):
        loss, n = loss_fn(model, batch)
        check_finite_all(loss, ctx, f"epoch {epoch + 1} step {step + 1}")
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()
        if ema is not None:
            ema.update_parameters(unwrap(model))
        value = loss.item()
        total += value * n
        seen += n
        if progress is not None:
            progress.step(epoch, value)
    seconds = time.perf_counter() - t0
    sums = all_reduce_sum(torch.tensor([total, seen], dtype=torch.float64), ctx)
    return EpochStats(sums[0].item() / max(sums[1].item(), 1), int(sums[1].item()), seconds, lr,
                      optimizer.param_groups[0]["lr"])


@dataclass(frozen=True)
class Task:
    """What a task (segmentation, pose) gives the shared loop; everything else is the engine's.

    ``loss``: see :func:`train_one_epoch`. ``evaluate(eval_model) -> {split: {name: value}}``
    runs on EVERY rank after each epoch (return ``{}`` where a rank has nothing; it may
    all-reduce). ``train_metrics(stats) -> {name: value}``: the task's names for the "train"
    row. ``best(metrics) -> {"score": s, "criterion": text, ...}`` ranks epochs (higher is
    better; best.pt is written when it improves); None: no best epoch. ``on_epoch(epoch,
    metrics)`` runs on the main rank after logging and before the epoch's checkpoint."""

    loss: LossFn
    evaluate: Callable[[nn.Module], dict] = lambda model: {}
    train_metrics: Callable[[EpochStats], dict] = lambda s: {"loss": s.loss, "samples": s.samples,
                                                             "seconds": s.seconds, "lr": s.lr}
    best: Callable[[dict], dict] | None = None
    on_epoch: Callable[[int, dict], None] | None = None


def fit(task: Task, state: TrainState, loader, ctx: DistContext, *, epochs: int, start: int = 0,
        checkpointer: Checkpointer, logger: MetricLogger, progress: Progress | None = None,
        best: dict | None = None) -> dict | None:
    """Train epochs ``start..epochs-1``: per epoch set the loader's epoch, :func:`train_one_epoch`,
    step the scheduler, evaluate, log every split at step = completed epochs, track the best
    epoch, checkpoint, report progress, and wait for every rank. Returns the best entry
    (``{"epoch", "score", "criterion", ...}``, or ``best`` unchanged without ``task.best``)."""
    for epoch in range(start, epochs):
        set_epoch(loader, epoch)
        stats = train_one_epoch(state.model, task.loss, loader, state.optimizer, ctx, epoch, scaler=state.scaler,
                                ema=state.ema, progress=progress)
        if state.scheduler is not None:
            state.scheduler.step()
            stats = replace(stats, lr_next=state.optimizer.param_groups[0]["lr"])
        metrics = {"train": task.train_metrics(stats), **task.evaluate(state.eval_model)}
        for split, values in metrics.items():
            if values:
                logger.log(epoch + 1, split, values)
        improved = False
        if task.best is not None:
            entry = {"epoch": epoch + 1, **task.best(metrics)}
            improved = best is None or entry["score"] > best["score"]
            best = entry if improved else best
        if task.on_epoch is not None and ctx.is_main:
            task.on_epoch(epoch, metrics)
        checkpointer.save(state, epoch + 1, metrics, best, improved)
        if progress is not None:
            progress.epoch_done(epoch, metrics)
        barrier(ctx)
    return best
