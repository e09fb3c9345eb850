"""The shared training engine: checkpoints, exact resume, logging, NaN guard, DDP on Gloo."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from torch import nn

from glovelabel.errors import TrainingError
from hpe_train import engine

torch.set_num_threads(1)


class NoisyDataset(torch.utils.data.Dataset):
    """Samples whose augmentation noise depends on (epoch, index) like the real datasets."""

    def __init__(self, n=24):
        g = np.random.default_rng(0)
        self.x = g.normal(size=(n, 4)).astype(np.float32)
        self.y = (self.x.sum(1) > 0).astype(np.int64)
        self.epoch = 0

    def set_epoch(self, epoch):
        self.epoch = epoch

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        rng = np.random.default_rng([5, self.epoch, i])
        return torch.from_numpy(self.x[i] + rng.normal(scale=0.1, size=4).astype(np.float32)), self.y[i]


def _model():
    torch.manual_seed(0)
    # Dropout draws from torch's global RNG, so exact resume needs that state restored too.
    return nn.Sequential(nn.Linear(4, 16), nn.ReLU(), nn.Dropout(0.3), nn.Linear(16, 2))


def _train(run_dir, epochs, resume=False, stop_after=None):
    ctx = engine.setup_distributed("cpu")
    engine.seed_everything(3)
    model = engine.wrap_model(_model(), ctx)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2, betas=(0.5, 0.999))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, 0.9)
    start = 0
    if resume:
        start = engine.load_checkpoint(run_dir / "last.pt", model=model, optimizer=opt, scheduler=sched)["epoch"]
    ds = NoisyDataset()
    loader = engine.make_loader(ds, 5, shuffle=True, ctx=ctx, workers=0, seed=11)
    log = engine.MetricLogger(run_dir, resume_step=start if resume else None)
    for epoch in range(start, epochs):
        engine.set_epoch(loader, epoch)
        total = 0.0
        for step, (x, y) in enumerate(loader):
            loss = nn.functional.cross_entropy(model(x), y)
            engine.check_finite(loss, f"epoch {epoch} step {step}")
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item()
        sched.step()
        log.log(epoch + 1, "train", {"loss": total})
        engine.save_checkpoint(run_dir / "last.pt", model=model, optimizer=opt, scheduler=sched,
                               epoch=epoch + 1, config={"model": "toy"}, metrics={"loss": total})
        if stop_after is not None and epoch + 1 == stop_after:
            break
    return model


def test_resume_is_exact(tmp_path):
    a = _train(tmp_path / "a", 3)
    _train(tmp_path / "b", 3, stop_after=1)
    b = _train(tmp_path / "b", 3, resume=True)
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb
        assert torch.equal(va, vb), ka
    rows_a = engine.MetricLogger.read(tmp_path / "a")
    rows_b = engine.MetricLogger.read(tmp_path / "b")
    assert [r["step"] for r in rows_b] == [1, 2, 3]
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]
    csv_lines = (tmp_path / "b" / "metrics.csv").read_text().splitlines()
    assert csv_lines[0] == "step,split,name,value" and len(csv_lines) == 4


def test_shuffle_depends_on_epoch_not_history():
    ctx = engine.setup_distributed("cpu")
    ds = NoisyDataset(10)
    l1 = engine.make_loader(ds, 10, shuffle=True, ctx=ctx, workers=0, seed=1)
    l2 = engine.make_loader(ds, 10, shuffle=True, ctx=ctx, workers=0, seed=1)
    engine.set_epoch(l1, 0)
    o0 = list(l1.sampler)
    engine.set_epoch(l1, 1)
    o1 = list(l1.sampler)
    engine.set_epoch(l2, 1)
    assert o1 == list(l2.sampler) and o0 != o1 and sorted(o0) == list(range(10))


def test_checkpoint_roundtrip_restores_rng_and_metadata(tmp_path):
    m = _model()
    opt = torch.optim.Adam(m.parameters())
    engine.seed_everything(1)
    engine.save_checkpoint(tmp_path / "c.pt", model=m, optimizer=opt, epoch=4, config={"model": "toy", "lr": 1e-3},
                           metrics={"f1": 0.5}, best={"f1": 0.5, "epoch": 4})
    expected = (np.random.rand(), torch.rand(1).item())
    np.random.rand(10)
    torch.rand(10)
    m2 = nn.Sequential(nn.Linear(4, 16), nn.ReLU(), nn.Dropout(0.3), nn.Linear(16, 2))
    ck = engine.load_checkpoint(tmp_path / "c.pt", model=m2)
    assert (np.random.rand(), torch.rand(1).item()) == expected
    assert ck["epoch"] == 4 and ck["config"]["lr"] == 1e-3 and ck["best"]["epoch"] == 4
    assert ck["tool_version"] and ck["torch_version"] == torch.__version__
    assert torch.equal(m2[0].weight, m[0].weight)
    assert not list(tmp_path.glob(".c.pt.*"))  # no temp file left behind


def test_bad_checkpoints_raise_training_error(tmp_path):
    with pytest.raises(TrainingError, match="no such checkpoint"):
        engine.load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip at all")
    with pytest.raises(TrainingError, match="junk.pt: not a readable"):
        engine.load_checkpoint(tmp_path / "junk.pt")
    torch.save({"state": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(TrainingError, match="not an hpe_train checkpoint"):
        engine.load_checkpoint(tmp_path / "other.pt")
    engine.save_checkpoint(tmp_path / "c.pt", model=_model(), optimizer=None, epoch=1, config={"model": "toy"},
                           metrics={})
    with pytest.raises(TrainingError, match="does not match the model"):
        engine.load_checkpoint(tmp_path / "c.pt", model=nn.Linear(3, 3))


def test_check_finite():
    engine.check_finite(torch.tensor(1.5), "epoch 0 step 0")
    with pytest.raises(TrainingError, match="NaN loss at epoch 2 step 7"):
        engine.check_finite(torch.tensor(float("nan")), "epoch 2 step 7")
    with pytest.raises(TrainingError):
        engine.check_finite(torch.tensor(float("inf")), "epoch 0 step 1")


def test_cpu_context_and_amp_off():
    ctx = engine.setup_distributed("cpu")
    assert (ctx.rank, ctx.world_size, ctx.is_main, ctx.backend) == (0, 1, True, None)
    assert not engine.amp_enabled(ctx)
    scaler = engine.make_scaler(ctx)
    assert not scaler.is_enabled()
    with engine.autocast(ctx):
        assert torch.ones(2).dtype == torch.float32
    with pytest.raises(TrainingError, match="unknown device"):
        engine.setup_distributed("tpu")


DDP_SCRIPT = textwrap.dedent("""
    import json, os, sys, torch
    from torch import nn
    from hpe_train import engine
    torch.set_num_threads(1)
    ctx = engine.setup_distributed("cpu")
    torch.manual_seed(0)
    model = engine.wrap_model(nn.Linear(3, 1), ctx)
    ds = torch.utils.data.TensorDataset(torch.arange(8.0).reshape(8, 1).repeat(1, 3), torch.ones(8, 1))
    loader = engine.make_loader(ds, 2, shuffle=True, ctx=ctx, workers=0, seed=0)
    engine.set_epoch(loader, 0)
    seen = [int(x[0, 0]) for xb, _ in loader for x in xb.split(1)]
    opt = torch.optim.SGD(model.parameters(), lr=0.01)
    for xb, yb in loader:
        opt.zero_grad(); nn.functional.mse_loss(model(xb), yb).backward(); opt.step()
    total = engine.all_reduce_sum(torch.tensor([float(len(seen))], dtype=torch.float64), ctx)
    w = engine.unwrap(model).weight.detach().flatten().tolist()
    out = json.dumps({"rank": ctx.rank, "world": ctx.world_size, "backend": ctx.backend, "seen": seen,
                      "total": total.item(), "w": w})
    open(f"rank{ctx.rank}.json", "w").write(out)
    del model, opt, loader  # as the trainers do: no live DDP reducer at exit
    engine.cleanup_distributed(ctx)
""")


@pytest.mark.slow
def test_ddp_gloo_two_processes(tmp_path, repo_root):
    script = tmp_path / "ddp.py"
    script.write_text(DDP_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(repo_root), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                          "--standalone", str(script)], capture_output=True, text=True, env=env,
                         timeout=180, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert sorted(r["rank"] for r in rows) == [0, 1]
    assert all(r["world"] == 2 and r["backend"] == "gloo" and r["total"] == 8.0 for r in rows)
    # Each rank sees a disjoint half of the data, and DDP keeps the weights identical.
    assert sorted(rows[0]["seen"] + rows[1]["seen"]) == list(range(8))
    assert rows[0]["w"] == rows[1]["w"]
