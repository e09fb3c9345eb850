"""Training, resume, leave-one-subject-out fold skipping, report, and CLI errors (tiny stand-in model)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from hpe_train.pose.train import TrainConfig, train


def quiet(*_a, **_k):
    pass


def cfg_for(data, out, model, **kw) -> TrainConfig:
    base = dict(data=str(data), out=str(out), model=model, test_subjects=("P2",), epochs=4, batch_size=8,
                workers=0, device="cpu", threads=1, lr=3e-3)
    base.update(kw)
    return TrainConfig(**base)


def test_short_training_lowers_loss_and_writes_eval(pose_data, tmp_path, tiny_model):
    from hpe_train.engine import MetricLogger

    # Without augmentation the 48 training crops are fixed, so the loss falls steadily.
    s = train(cfg_for(pose_data, tmp_path / "run", tiny_model, epochs=6, augment=False), progress=False, log=quiet)
    rows = MetricLogger.read(tmp_path / "run")
    losses = [r["loss"] for r in rows if r["split"] == "train"]
    assert len(losses) == 6 and max(losses[-2:]) < 0.6 * losses[0], losses
    assert s["test_subjects"] == ["P2"] and s["train_subjects"] == ["P0", "P1"]
    assert s["network"]["frames"] == 24 and np.isfinite(s["network"]["mean_error_mm"])
    assert 0 < s["baseline"]["mean_error_mm"] < 200
    with np.load(tmp_path / "run" / "eval.npz") as z:
        assert z["net_err_mm"].shape == (24, 21) and z["base_err_mm"].shape == (24, 21)
        assert np.isclose(z["net_err_mm"].mean(), s["network"]["mean_error_mm"], rtol=1e-5)
    assert (tmp_path / "run" / "done.json").exists()


def test_resume_matches_uninterrupted_run(pose_data, tmp_path, tiny_model):
    full = train(cfg_for(pose_data, tmp_path / "a", tiny_model, epochs=3), progress=False, log=quiet)

    class Kill(Exception):
        pass

    def killer(msg):
        if msg.startswith("epoch 2/3"):
            raise Kill  # dies before epoch 2's checkpoint: last.pt holds epoch 1

    cfg = cfg_for(pose_data, tmp_path / "b", tiny_model, epochs=3)
    with pytest.raises(Kill):
        train(cfg, progress=False, log=killer)
    assert not (tmp_path / "b" / "done.json").exists()
    with pytest.raises(Exception, match="pass --resume"):
        train(cfg, progress=False, log=quiet)
    seen = []
    resumed = train(cfg, resume=True, progress=False, log=seen.append)
    assert any("resuming" in m and "after epoch 1" in m for m in seen)
    assert resumed["network"]["mean_error_mm"] == pytest.approx(full["network"]["mean_error_mm"], rel=1e-6)


def test_resume_refuses_changed_options(pose_data, tmp_path, tiny_model):
    cfg = cfg_for(pose_data, tmp_path / "c", tiny_model, epochs=2)

    def stop(msg):
        if msg.startswith("epoch 2/2"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, progress=False, log=stop)
    with pytest.raises(Exception, match="saved with different lr"):
        train(replace(cfg, lr=1e-2), resume=True, progress=False, log=quiet)


def test_loo_skips_finished_folds_and_resumes_partial(pose_data, tmp_path, tiny_model):
    from hpe_train.pose.loo import run_loo

    base = cfg_for(pose_data, tmp_path, tiny_model, epochs=1)
    run = tmp_path / "loo"
    states = run_loo(base, run, progress=False, log=quiet)
    assert states == {"P0": "done", "P1": "done", "P2": "done"}
    rep = json.loads((run / "report" / "report.json").read_text())
    assert set(rep["per_subject"]) == {"P0", "P1", "P2"}
    assert rep["average"]["network_mm"] == pytest.approx(np.mean([v["network_mm"] for v in rep["per_subject"].values()]))
    for png in ("per_subject.png", "per_joint.png", "frames_within.png", "curves.png"):
        assert (run / "report" / png).stat().st_size > 5000
    stamp = {s: (run / f"fold-{s}" / "last.pt").stat().st_mtime_ns for s in ("P0", "P1", "P2")}
    (run / "fold-P1" / "done.json").unlink()  # as if killed after its last checkpoint
    msgs = []
    run_loo(base, run, progress=False, log=msgs.append)
    assert "fold P0: finished, skipped" in msgs and "fold P2: finished, skipped" in msgs
    assert "fold P1: resuming" in msgs
    assert (run / "fold-P0" / "last.pt").stat().st_mtime_ns == stamp["P0"]
    assert (run / "fold-P1" / "done.json").exists()
    with pytest.raises(Exception, match="different options"):
        run_loo(replace(base, lr=0.5), run, progress=False, log=quiet)


def test_loo_single_fold(pose_data, tmp_path, tiny_model):
    from hpe_train.pose.loo import run_loo

    states = run_loo(cfg_for(pose_data, tmp_path, tiny_model, epochs=1), tmp_path / "l", only_fold="1",
                     progress=False, log=quiet)
    assert states == {"P0": "new", "P1": "done", "P2": "new"}
    assert not (tmp_path / "l" / "report").exists()


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hpe_train.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("args,msg", [
    (["pose", "train", "--data", "{d}", "--out", "{o}", "--test-subjects", "P7"], "subject P7 is not in the data"),
    (["pose", "train", "--data", "{o}/nope", "--out", "{o}", "--test-subjects", "P0"], "not a directory of pose shards"),
    (["pose", "train", "--data", "{d}", "--out", "{o}", "--test-subjects", "P0", "--model", "handseg-8"],
     "is a seg model"),
    (["pose", "report", "{o}"], "no finished run here"),
    (["pose", "loo", "--data", "{d}", "--out", "{o}", "--subjects", "P0,P9"], "subject P9 is not in"),
])
def test_cli_errors_one_line_exit_2(pose_data, tmp_path, args, msg):
    r = cli(*[a.format(d=pose_data, o=tmp_path) for a in args])
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert msg in " ".join(r.stderr.split()) and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_evaluate_run_matches_training_eval(pose_data, tmp_path, tiny_model):
    from hpe_train.pose.train import evaluate_run

    s = train(cfg_for(pose_data, tmp_path / "e", tiny_model, epochs=1), progress=False, log=quiet)
    r = evaluate_run(tmp_path / "e", device="cpu")
    assert r["epoch"] == 1 and r["subjects"] == ["P2"]
    assert r["network"]["mean_error_mm"] == pytest.approx(s["network"]["mean_error_mm"], rel=1e-5)
    assert r["baseline"]["mean_error_mm"] == pytest.approx(s["baseline"]["mean_error_mm"], rel=1e-6)
    other = evaluate_run(tmp_path / "e", subjects=["P0"], device="cpu")
    assert other["network"]["frames"] == 24 and "P0" in other["text"]
