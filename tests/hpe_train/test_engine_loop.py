"""The engine's shared loop: fit / train_one_epoch with a Task, the Checkpointer (best / last,
resume, config), the AveragedModel EMA against the hand-written one it replaced, Progress."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from torch import nn

from glovelabel.errors import TrainingError
from hpe_train import engine

torch.set_num_threads(1)


class RefWeightEMA:
    """The weight EMA hpe_train.seg.train used before engine.make_ema (kept as the reference)."""

    def __init__(self, model: nn.Module, decay: float):
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.decay = float(decay)
        self.steps = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.steps += 1
        d = min(self.decay, (1 + self.steps) / (10 + self.steps))
        src = model.state_dict()
        for k, v in self.model.state_dict().items():
            if v.dtype.is_floating_point:
                v.lerp_(src[k].detach(), 1.0 - d)
            else:
                v.copy_(src[k])


def _bn_model():
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(1, 4, 3, padding=1), nn.BatchNorm2d(4), nn.ReLU(), nn.Flatten(),
                         nn.Linear(4 * 6 * 6, 2))


def _data(n=24):
    g = torch.Generator().manual_seed(1)
    x = torch.randn(n, 1, 6, 6, generator=g)
    return torch.utils.data.TensorDataset(x, (x.mean((1, 2, 3)) > 0).long())


def _loss(model, batch):
    x, y = batch
    return nn.functional.cross_entropy(model(x), y), len(x)


def _sgd_steps(model, n, callback):
    opt = torch.optim.SGD(model.parameters(), lr=0.1, momentum=0.9)
    loader = torch.utils.data.DataLoader(_data(), batch_size=6)
    for _ in range(n):
        for batch in loader:
            opt.zero_grad()
            _loss(model, batch)[0].backward()
            opt.step()
            callback()


def _assert_same_state(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k


@pytest.mark.parametrize("decay", [0.5, 0.9])  # 0.5: the cap min(decay, ...) takes over from step 8 on
def test_ema_equals_the_hand_written_one_bit_for_bit(decay):
    model = _bn_model()
    ref, ema = RefWeightEMA(model, decay), engine.make_ema(model, decay)

    def both():
        ref.update(model)
        ema.update_parameters(model)

    _sgd_steps(model, 3, both)  # 12 steps
    assert engine.ema_steps(ema) == ref.steps == 12
    _assert_same_state(ref.model.state_dict(), ema.module.state_dict())
    # BatchNorm statistics are averaged (floats) or copied (the step counter), not frozen.
    bn = ema.module[1]
    assert not torch.equal(bn.running_mean, torch.zeros(4)) and int(bn.num_batches_tracked) == 12
    assert not any(p.requires_grad for p in ema.module.parameters())


def _state(ema: float = 0.0) -> engine.TrainState:
    model = _bn_model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, 0.9)
    return engine.TrainState(model, opt, sched, engine.make_scaler(engine.setup_distributed("cpu")),
                             engine.make_ema(model, ema) if ema else None)


SCORES = {1: 0.5, 2: 0.4, 3: 0.7, 4: 0.6}


def _fit(run_dir, epochs, *, resume=False, ema=0.9, stop_after=None):
    ctx = engine.setup_distributed("cpu")
    engine.seed_everything(3)
    state = _state(ema)
    ckpt = engine.Checkpointer(run_dir, {"model": "toy", "lr": 1e-2}, is_main=True)
    start, best = 0, None
    if resume:
        ck = ckpt.resume(state)
        start, best = int(ck["epoch"]), ck["best"]
    loader = engine.make_loader(_data(), 5, shuffle=True, ctx=ctx, workers=0, seed=11)
    done = []

    def evaluate(model):
        done.append(len(done))
        return {"val": {"f1": SCORES[start + len(done)]}}

    def best_of(metrics):
        return {"score": metrics["val"]["f1"], "criterion": "val f1"}

    task = engine.Task(loss=_loss, evaluate=evaluate, best=best_of)
    log = engine.MetricLogger(run_dir, resume_step=start if resume else None)
    best = engine.fit(task, state, loader, ctx, epochs=stop_after or epochs, start=start, checkpointer=ckpt,
                      logger=log, best=best)
    log.close()
    return state, best


def test_fit_keeps_best_and_last_and_resumes_exactly(tmp_path):
    a, best = _fit(tmp_path / "a", 4)
    assert best["epoch"] == 3 and best["score"] == 0.7 and best["criterion"] == "val f1"
    last = engine.load_checkpoint(tmp_path / "a" / "last.pt", restore_rng=False)
    top = engine.load_checkpoint(tmp_path / "a" / "best.pt", restore_rng=False)
    assert last["epoch"] == 4 and top["epoch"] == 3 and top["best"]["epoch"] == 3
    assert last["config"] == top["config"] == {"model": "toy", "lr": 1e-2}
    assert last["metrics"]["val"] == {"f1": 0.6} and set(last["metrics"]["train"]) == {"loss", "samples", "seconds",
                                                                                        "lr"}
    assert last["metrics"]["train"]["samples"] == 24
    # With an EMA, model_state is the average; the optimiser's weights travel beside it.
    _assert_same_state(last["model_state"], a.ema.module.state_dict())
    _assert_same_state(last["train_model_state"], a.model.state_dict())
    assert last["ema_steps"] == engine.ema_steps(a.ema) == 4 * 5
    rows = engine.MetricLogger.read(tmp_path / "a")
    assert [(r["step"], r["split"]) for r in rows] == [(e, s) for e in (1, 2, 3, 4) for s in ("train", "val")]
    assert [r["lr"] for r in rows if r["split"] == "train"] == pytest.approx([1e-2 * 0.9 ** e for e in range(4)])

    _fit(tmp_path / "b", 4, stop_after=2)
    b, best_b = _fit(tmp_path / "b", 4, resume=True)
    assert best_b == best
    _assert_same_state(a.model.state_dict(), b.model.state_dict())
    _assert_same_state(a.ema.module.state_dict(), b.ema.module.state_dict())
    assert int(a.ema.n_averaged) == int(b.ema.n_averaged)
    rows_b = engine.MetricLogger.read(tmp_path / "b")
    assert [(r["split"], r.get("loss"), r.get("f1")) for r in rows_b] == [(r["split"], r.get("loss"), r.get("f1"))
                                                                          for r in rows]


def test_checkpoint_of_the_hand_written_ema_resumes_the_same(tmp_path):
    # What seg training wrote before make_ema: model_state = the average, train_model_state and
    # ema_steps beside it. Resuming it with the AveragedModel EMA continues the same average.
    model = _bn_model()
    ref = RefWeightEMA(model, 0.95)
    _sgd_steps(model, 1, lambda: ref.update(model))
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    engine.save_checkpoint(tmp_path / "last.pt", model=ref.model, optimizer=opt, epoch=1, config={"model": "toy"},
                           metrics={}, extra={"train_model_state": model.state_dict(), "ema_steps": ref.steps})
    fresh = _bn_model()
    state = engine.TrainState(fresh, torch.optim.SGD(fresh.parameters(), lr=0.1), ema=engine.make_ema(fresh, 0.95))
    engine.Checkpointer(tmp_path, {}).resume(state)
    assert engine.ema_steps(state.ema) == ref.steps == 4
    _assert_same_state(state.model.state_dict(), model.state_dict())
    _assert_same_state(state.ema.module.state_dict(), ref.model.state_dict())
    ref.update(model)
    state.ema.update_parameters(state.model)
    _assert_same_state(state.ema.module.state_dict(), ref.model.state_dict())


def test_resume_with_ema_of_a_run_without_it_is_refused(tmp_path):
    state = _state()
    engine.Checkpointer(tmp_path, {"model": "toy"}).save(state, 1, {})
    assert not (tmp_path / "best.pt").exists()  # best.pt only when the score improved
    with pytest.raises(TrainingError, match="trained without --ema"):
        engine.Checkpointer(tmp_path, {}).resume(_state(ema=0.9))


def test_checkpointer_writes_nothing_off_the_main_rank(tmp_path):
    engine.Checkpointer(tmp_path, {}, is_main=False).save(_state(), 1, {}, improved=True)
    assert not list(tmp_path.iterdir())


def test_train_one_epoch_stops_on_nan_before_the_step():
    ctx = engine.setup_distributed("cpu")
    model = _bn_model()
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    before = copy.deepcopy(model.state_dict())
    seen = []

    def loss(m, batch):
        seen.append(1)
        value, n = _loss(m, batch)
        return value * (float("nan") if len(seen) == 2 else 1.0), n

    loader = torch.utils.data.DataLoader(_data(12), batch_size=6)
    with pytest.raises(TrainingError, match="NaN loss at epoch 5 step 2: loss is nan"):
        engine.train_one_epoch(model, loss, loader, opt, ctx, 4)
    assert len(seen) == 2 and not torch.equal(model[0].weight, before["0.weight"])  # step 1 was taken
    stats = engine.train_one_epoch(model, _loss, loader, opt, ctx, 0)
    assert stats.samples == 12 and np.isfinite(stats.loss) and stats.lr == stats.lr_next == 0.1


def test_progress_off_is_silent_and_summary_lines_print(capsys):
    with engine.Progress(False, 3, 0, 4) as bar:
        bar.step(0, 1.0)
        bar.epoch_done(0, {"train": {"loss": 1.0}})
    assert capsys.readouterr().out == ""

    class Bar(engine.Progress):
        def summary(self, epoch, metrics):
            return f"epoch {epoch + 1}: {metrics['train']['loss']:.1f}"

    with Bar(True, 2, 1, 3) as bar:
        for _ in range(3):
            bar.step(1, 0.5)
        bar.epoch_done(1, {"train": {"loss": 0.5}})
    assert "epoch 2: 0.5" in capsys.readouterr().out
