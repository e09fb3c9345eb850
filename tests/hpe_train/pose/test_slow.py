"""Slow pose tests: DDP training under torchrun (gloo, 2 CPU processes) and leave-one-out folds
running as concurrent child processes (--fold-devices cpu,cpu) with a real CrossInfoMobileNet."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

DDP_SCRIPT = textwrap.dedent("""
    import json, sys, torch
    from torch import nn
    from hpe_train.models.registry import register_model
    from hpe_train.pose.train import TrainConfig, train
    torch.set_num_threads(1)
    PALM = [0, 1, 5, 9, 13, 17]
    FING = [i for i in range(21) if i not in PALM]

    class Tiny(nn.Module):
        def __init__(self):
            super().__init__()
            self.c = nn.Conv2d(1, 8, 4, 4)
            self.h = nn.Conv2d(8, 21, 1)
            self.f = nn.Linear(8 * 36, 63)
        def forward(self, x):
            f = torch.relu(self.c(x))
            h = self.h(f)
            j = self.f(nn.functional.adaptive_avg_pool2d(f, 6).flatten(1)).view(-1, 21, 3)
            return {"joints": j, "palm_joints": j[:, PALM], "finger_joints": j[:, FING], "heatmaps": h,
                    "palm_heatmaps": h[:, PALM], "finger_heatmaps": h[:, FING]}

    register_model("ddp-tiny", Tiny, input_shape=(1, 96, 96), task="pose")
    cfg = TrainConfig(data=sys.argv[1], out=sys.argv[2], model="ddp-tiny", test_subjects=("P2",), epochs=2,
                      batch_size=8, workers=0, device="cpu", threads=1)
    train(cfg, progress=False)
""")


@pytest.mark.slow
def test_ddp_training_two_gloo_processes(pose_data, tmp_path, repo_root):
    from hpe_train.engine import MetricLogger

    script = tmp_path / "ddp_pose.py"
    script.write_text(DDP_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(repo_root), "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        str(script), str(pose_data), str(tmp_path / "run")], capture_output=True, text=True,
                       env=env, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    ev = json.loads((tmp_path / "run" / "eval.json").read_text())
    assert ev["network"]["frames"] == 24 and ev["train_subjects"] == ["P0", "P1"]
    rows = [x for x in MetricLogger.read(tmp_path / "run") if x["split"] == "train"]
    # Two ranks, each its half of every batch: together they see all 48 training crops an epoch.
    assert [x["samples"] for x in rows] == [48, 48]
    assert (tmp_path / "run" / "done.json").exists()


@pytest.mark.slow
def test_loo_folds_as_concurrent_child_processes(pose_data, tmp_path):
    from hpe_train.pose.loo import run_loo
    from hpe_train.pose.train import TrainConfig

    base = TrainConfig(data=str(pose_data), out="", model="crossinfomobilenet-64", epochs=1, batch_size=4,
                       workers=0, device="cpu", threads=1, max_train_frames=8)
    msgs = []
    states = run_loo(base, tmp_path / "loo", fold_devices=["cpu", "cpu"], progress=False, log=msgs.append)
    assert states == {"P0": "done", "P1": "done", "P2": "done"}, msgs
    assert sum("started on cpu" in m for m in msgs) == 3
    # Two slots on the same device name: the first two folds start before either finishes.
    started = [i for i, m in enumerate(msgs) if "started on cpu" in m]
    finished = [i for i, m in enumerate(msgs) if "finished on cpu" in m]
    assert started[1] < finished[0]
    rep = json.loads((tmp_path / "loo" / "report" / "report.json").read_text())
    assert rep["table"][0]["params"] > 1_000_000 and rep["table"][0]["neurons"] == 64
    assert "y convention" not in (tmp_path / "loo" / "fold-P0" / "train.log").read_text()
