"""`hpe-train seg train / eval / report / compare / export` end to end on tiny blob shards."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from glovelabel.cliutil import run_app
from glovelabel.shards import Status
from hpe_train.cli import app
from hpe_train.engine import load_checkpoint

SMALL = ["--size", "64x48", "--batch-size", "8", "--workers", "0", "--quiet", "--device", "cpu", "--threads", "1"]


def _train(data, out, *extra):
    args = ["seg", "train", *sum((["--data", str(d)] for d in data), []), "--out", str(out), *SMALL, *extra]
    return run_app(app, args)


@pytest.fixture
def trained(tmp_path, blob_shards):
    run = tmp_path / "run"
    assert _train(blob_shards[:2], run, "--epochs", "2", "--val-recordings", "rec-b") == 0
    return run


def test_train_writes_checkpoints_and_metrics(trained):
    for f in ("last.pt", "best.pt", "config.json", "metrics.csv", "metrics.jsonl", "summary.json"):
        assert (trained / f).is_file(), f
    ck = load_checkpoint(trained / "last.pt", restore_rng=False)
    assert ck["epoch"] == 2 and ck["config"]["model"] == "handseg-8" and ck["config"]["lr"] == 2e-4
    assert ck["config"]["betas"] == [0.5, 0.999] and ck["config"]["val_data"]["recordings"] == ["rec-b"]
    assert ck["config"]["train_data"]["recordings"] == ["rec-a"]
    aug = ck["config"]["augment_params"]  # the CLI defaults are the thesis's ranges
    assert aug["translate_x"] == [-0.20, 0.52] and aug["flip_prob"] == 0.5 and aug["rotation_deg"] == 45.0
    rows = [json.loads(r) for r in (trained / "metrics.jsonl").read_text().splitlines()]
    assert [(r["step"], r["split"]) for r in rows] == [(1, "train"), (1, "val"), (2, "train"), (2, "val")]
    assert all(np.isfinite(r["loss"]) for r in rows if r["split"] == "train")
    assert all(0 <= r["hand_f1"] <= 1 for r in rows if r["split"] == "val")
    best = load_checkpoint(trained / "best.pt", restore_rng=False)
    assert best["best"]["epoch"] in (1, 2) and best["best"]["criterion"] == "val hand_f1"


def test_refuses_to_overwrite_and_resume_needs_checkpoint(trained, blob_shards, tmp_path, capsys):
    before = (trained / "last.pt").read_bytes()
    assert _train(blob_shards[:2], trained, "--epochs", "2") == 2
    assert "--resume" in capsys.readouterr().err
    assert (trained / "last.pt").read_bytes() == before
    assert _train(blob_shards[:2], tmp_path / "fresh", "--resume") == 2
    assert "nothing to resume" in capsys.readouterr().err


def test_resume_equals_uninterrupted(tmp_path, blob_shards, monkeypatch):
    # The cosine schedule and auto class weights must survive the restart too.
    common = ["--val-recordings", "rec-b", "--seed", "4", "--lr-schedule", "cosine", "--class-weights", "auto"]
    assert _train(blob_shards[:2], tmp_path / "full", "--epochs", "2", *common) == 0
    import hpe_train.seg.train as tr

    def killed(self, epoch, *a):  # a Ctrl-C right after epoch 1's checkpoints were written
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(tr._Bar, "epoch_done", killed)
        assert _train(blob_shards[:2], tmp_path / "cut", "--epochs", "2", *common) == 130
    assert load_checkpoint(tmp_path / "cut" / "last.pt", restore_rng=False)["epoch"] == 1
    assert _train(blob_shards[:2], tmp_path / "cut", "--epochs", "2", "--resume", *common) == 0
    ca = load_checkpoint(tmp_path / "full" / "last.pt", restore_rng=False)
    cb = load_checkpoint(tmp_path / "cut" / "last.pt", restore_rng=False)
    a, b = ca["model_state"], cb["model_state"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert ca["scheduler_state"]["last_epoch"] == cb["scheduler_state"]["last_epoch"] == 2
    w = ca["config"]["class_weights_used"]
    assert w[0] == 1.0 and w[1] > 1 and w[2] > 1  # hands are rarer than background


def test_ema_checkpoints_hold_averaged_weights_and_resume_exactly(tmp_path, blob_shards, monkeypatch):
    common = ["--val-recordings", "rec-b", "--seed", "5", "--ema", "0.9"]
    assert _train(blob_shards[:2], tmp_path / "full", "--epochs", "2", *common) == 0
    ck = load_checkpoint(tmp_path / "full" / "last.pt", restore_rng=False)
    avg, raw = ck["model_state"], ck["train_model_state"]
    assert ck["config"]["ema"] == 0.9 and ck["ema_steps"] > 0 and avg.keys() == raw.keys()
    # the average lags the optimiser's weights: equal in shape, not in value, and finite
    w = "blocks.0.conv.weight"
    assert avg[w].shape == raw[w].shape and not torch.equal(avg[w], raw[w]) and torch.isfinite(avg[w]).all()
    import hpe_train.seg.train as tr

    def killed(self, epoch, *a):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(tr._Bar, "epoch_done", killed)
        assert _train(blob_shards[:2], tmp_path / "cut", "--epochs", "2", *common) == 130
    assert _train(blob_shards[:2], tmp_path / "cut", "--epochs", "2", "--resume", *common) == 0
    cb = load_checkpoint(tmp_path / "cut" / "last.pt", restore_rng=False)
    for key in ("model_state", "train_model_state"):
        assert all(torch.equal(ck[key][k], cb[key][k]) for k in ck[key]), key
    assert cb["ema_steps"] == ck["ema_steps"]


def test_user_errors_exit_2_one_line(tmp_path, make_shard, blob_shards, capsys):
    unrev = make_shard(tmp_path / "u.h5", "u", 3, 0, status=Status.UNREVIEWED)
    assert _train([unrev], tmp_path / "r1", "--val-fraction", "0") == 2
    err = capsys.readouterr().err
    assert "--include-unreviewed" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert _train([unrev], tmp_path / "r1", "--val-fraction", "0", "--include-unreviewed", "--epochs", "1") == 0
    assert _train([tmp_path / "missing"], tmp_path / "r2") == 2
    assert "no such shard" in capsys.readouterr().err
    other = make_shard(tmp_path / "o.h5", "o", 2, 0, h=64, w=80)
    assert _train(blob_shards + [other], tmp_path / "r3") == 2
    assert "different resolutions" in capsys.readouterr().err
    (tmp_path / "bad.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"garbage" * 10)
    assert _train([tmp_path / "bad.h5"], tmp_path / "r4") == 2
    assert "bad.h5" in capsys.readouterr().err
    assert not (tmp_path / "r2").exists() or not (tmp_path / "r2" / "last.pt").exists()


def test_bad_options_exit_2(tmp_path, blob_shards, capsys):
    assert _train(blob_shards, tmp_path / "r", "--class-weights", "1,2") == 2
    assert "--class-weights" in capsys.readouterr().err
    assert _train(blob_shards, tmp_path / "r", "--lr-schedule", "step") == 2
    assert _train(blob_shards, tmp_path / "r", "--size", "100x50") == 2
    assert "multiple of 16" in capsys.readouterr().err
    for bad in ("0.5", "0.3,-0.1", "a,b"):
        assert _train(blob_shards, tmp_path / "r", "--translate-x", bad) == 2
        err = capsys.readouterr().err
        assert "--translate-x" in err and err.count("\n") == 1
    # SMALL trains at 64x48: a window must be multiples of 16 inside it
    for opt, bad in (("--crop", "16x"), ("--crop", "24x16"), ("--crop", "80x48"), ("--ema", "1.5")):
        assert _train(blob_shards, tmp_path / "r", opt, bad) == 2
        err = capsys.readouterr().err
        assert opt in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "r" / "last.pt").exists()


def test_malformed_sizes_and_ranges_are_one_line_exit_2_even_under_python_O(tmp_path):
    # The checks must not be asserts, which `python -O` strips. One interpreter runs every case.
    cases = [("--size", "320"), ("--size", "axb"), ("--size", "0x240"), ("--size", "320x240x3"),
             ("--crop", "160"), ("--crop", "-16x16"), ("--translate-x", "0.1"), ("--translate-x", "0.1,0.2,0.3")]
    script = ("import sys; from glovelabel.cliutil import run_app; from hpe_train.cli import app\n"
              f"for opt, bad in {cases!r}:\n"
              f"    print(run_app(app, ['seg', 'train', '--data', {str(tmp_path / 'd')!r}, "
              f"'--out', {str(tmp_path / 'r')!r}, opt, bad]))\n")
    r = subprocess.run([sys.executable, "-O", "-c", script], capture_output=True, text=True)
    assert r.stdout.split() == ["2"] * len(cases), r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == len(cases) and "Traceback" not in r.stderr
    for (opt, bad), line in zip(cases, lines, strict=True):
        assert f"{opt} must" in line and repr(bad) in line, line


def test_nan_loss_keeps_previous_checkpoint(tmp_path, blob_shards, monkeypatch):
    run = tmp_path / "nan"
    assert _train(blob_shards[:2], run, "--epochs", "1", "--val-recordings", "rec-b") == 0
    good = (run / "last.pt").read_bytes()
    import hpe_train.seg.train as tr

    real = torch.nn.CrossEntropyLoss

    class NaNLoss(real):
        def forward(self, a, b):
            return super().forward(a, b) * float("nan")

    monkeypatch.setattr(tr.nn, "CrossEntropyLoss", NaNLoss)
    assert _train(blob_shards[:2], run, "--epochs", "2", "--val-recordings", "rec-b", "--resume") == 2
    assert (run / "last.pt").read_bytes() == good


def test_eval_report_compare_export(trained, blob_shards, tmp_path, capsys):
    rep = trained / "eval"
    assert run_app(app, ["seg", "eval", "--checkpoint", str(trained / "best.pt"), "--data", str(blob_shards[2]),
                         "--out", str(rep), "--quiet", "--device", "cpu", "--samples", "3"]) == 0
    d = json.loads((rep / "report.json").read_text())
    assert d["info"]["frames"] == 8 and d["info"]["recordings"] == ["rec-c"] and d["info"]["overlap_with_training"] == []
    cm = np.array(d["raw"]["confusion"])
    assert cm.sum() == 8 * 48 * 64 == np.array(d["postprocessed"]["confusion"]).sum()
    assert np.array(d["component_vote"]["confusion"]).sum() == cm.sum()
    # Post-processing only ever turns hand pixels into background or into the other hand: the
    # ground-truth rows (supports) are the same in all three matrices.
    for part in ("postprocessed", "component_vote"):
        assert (np.array(d[part]["confusion"]).sum(1) == cm.sum(1)).all()
    for part in ("raw", "postprocessed", "component_vote"):
        for c in ("background", "left", "right"):
            assert 0 <= d[part]["classes"][c]["f1"] <= 1
    assert d["raw"]["classes"]["left"]["support"] == cm[1].sum() > 0
    for f in ("report.md", "scores.png", "samples.png"):
        assert (rep / f).stat().st_size > 100
    assert (rep / "samples.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "macro hand F1" in (rep / "report.md").read_text() and "F1 (vote)" in (rep / "report.md").read_text()
    # Refuses to overwrite without --force.
    assert run_app(app, ["seg", "eval", "--checkpoint", str(trained / "best.pt"), "--data", str(blob_shards[2]),
                         "--out", str(rep), "--quiet"]) == 2
    assert "--force" in capsys.readouterr().err

    assert run_app(app, ["seg", "report", str(trained)]) == 0
    md = (trained / "report" / "training.md").read_text()
    assert md.count("\n| 1 |") == 1 and (trained / "report" / "training.png").is_file()

    cmp_dir = tmp_path / "cmp"
    assert run_app(app, ["seg", "compare", str(trained), "--out", str(cmp_dir), "--iters", "2"]) == 0
    c = json.loads((cmp_dir / "comparison.json").read_text())
    assert c["runs"][0]["params"] == 78_795 and c["runs"][0]["mult_adds"] == 81_868_800 * 64 * 48 // (320 * 240)
    assert c["runs"][0]["ms_per_frame"] > 0
    assert c["runs"][0]["component_vote"] == d["component_vote"]
    assert "With the component vote" in (cmp_dir / "comparison.md").read_text()
    for f in ("precision.png", "recall.png", "f1.png", "comparison.md"):
        assert (cmp_dir / f).is_file()

    onnx_path = tmp_path / "m.onnx"
    assert run_app(app, ["seg", "export", "--checkpoint", str(trained / "best.pt"), "--format", "onnx",
                         "--out", str(onnx_path)]) == 0
    import onnxruntime as ort

    from hpe_train.seg.evaluate import load_model

    model, _ = load_model(trained / "best.pt")
    x = np.random.default_rng(0).uniform(-1, 1, (3, 1, 48, 64)).astype(np.float32)
    got = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"]).run(None, {"depth": x})[0]
    with torch.no_grad():
        want = model(torch.from_numpy(x)).numpy()
    assert got.shape == (3, 3, 48, 64) and np.abs(got - want).max() < 1e-4
    ts = tmp_path / "m.ts.pt"
    assert run_app(app, ["seg", "export", "--checkpoint", str(trained / "best.pt"), "--format", "torchscript",
                         "--out", str(ts)]) == 0
    with torch.no_grad():
        assert torch.allclose(torch.jit.load(str(ts))(torch.from_numpy(x)), torch.from_numpy(want), atol=1e-5)
    assert run_app(app, ["seg", "export", "--checkpoint", str(trained / "best.pt"), "--format", "tflite",
                         "--out", str(tmp_path / "x")]) == 2


def test_predictor_matches_eval_model(trained, make_frame):
    from hpe_train.seg.evaluate import load_model
    from hpe_train.seg.infer import HandSegPredictor

    seg = HandSegPredictor(trained / "best.pt")
    depth, _ = make_frame(np.random.default_rng(5), 96, 128)  # twice the 64x48 training size
    labels = seg.predict(depth, postprocess=False)
    assert labels.shape == (96, 128) and labels.dtype == np.uint8 and set(np.unique(labels)) <= {0, 1, 2}
    model, _ = load_model(trained / "best.pt")
    from hpe_train.seg.dataset import normalize_depth, resize_depth

    x = torch.from_numpy(normalize_depth(resize_depth(depth, (64, 48))))[None, None]
    with torch.no_grad():
        want = model(x)[0].argmax(0).numpy()
    np.testing.assert_array_equal(labels[::2, ::2], want)
    import cv2

    for mode in ("vote", "largest", True):
        post = seg.predict(depth, postprocess=mode)
        for c in (1, 2):  # post-processing leaves at most one connected blob per hand
            assert cv2.connectedComponents((post == c).astype(np.uint8), connectivity=8)[0] - 1 <= 1
    from hpe_train.seg.metrics import component_vote

    with torch.no_grad():
        probs = torch.softmax(model(x)[0], 0).numpy()
    np.testing.assert_array_equal(seg.predict(depth)[::2, ::2], component_vote(probs))  # the default
    with pytest.raises(ValueError, match="postprocess must be one of"):
        seg.predict(depth, postprocess="median")
