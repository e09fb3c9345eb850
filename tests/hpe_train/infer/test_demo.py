"""``hpe-train demo`` end to end on tiny inputs (untrained checkpoints): depth PNG folders,
shards, recordings; joints.jsonl valid, overlay and stills written; bad input is one line."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from glovelabel.cliutil import run_app
from hpe_train.cli import app
from hpe_train.infer.jsonl import read_jsonl


@pytest.fixture(scope="module")
def depth_folder(tmp_path_factory, right_hand):
    """Four 320x240 16-bit depth PNGs (mm) of a right hand moving right, nothing else."""
    depth, _, _, _ = right_hand
    d = tmp_path_factory.mktemp("pngs")
    for i in range(4):
        mm = np.rint(np.nan_to_num(np.roll(depth, 4 * i, axis=1)) * 1000).astype(np.uint16)
        cv2.imwrite(str(d / f"{i:05d}.png"), mm)
    return d


def _demo(args, ckpts):
    return run_app(app, ["demo", *map(str, args), "--seg-model", str(ckpts["seg"]), "--pose-model",
                         str(ckpts["pose"]), "--quiet"])


def test_depth_folder_in_joints_overlay_out(depth_folder, ckpts, tmp_path):
    out = tmp_path / "out"
    assert _demo([depth_folder, "-o", out, "--intrinsics", "241.42,241.42,160,120", "--depth-scale", "1000",
                  "--stills", "2"], ckpts) == 0
    recs = read_jsonl(out / "joints.jsonl")  # validates every line against the documented layout
    assert [r["frame"] for r in recs] == [0, 1, 2, 3]
    assert [r["source"] for r in recs] == [f"{i:05d}.png" for i in range(4)]
    assert all(r["hands"] or r["failure"] for r in recs)
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 4 and s["input_kind"] == "depth PNG folder" and not s["has_color"]
    assert set(s["ms_per_frame"]) >= {"read_ms", "seg_ms", "pose_ms", "overlay_ms", "total"}
    assert len(s["outputs"]["stills"]) == 2
    still = cv2.imread(s["outputs"]["stills"][0])
    assert still.shape == (480, 640, 3)  # the 2x2 panel grid of 320x240 panels
    import av

    with av.open(str(out / "overlay.mp4")) as c:
        frames = [f for f in c.decode(video=0)]
    assert len(frames) == 4 and (frames[0].width, frames[0].height) == (640, 480)
    # A second run into the same folder needs --force.
    assert _demo([depth_folder, "-o", out, "--intrinsics", "241.42,241.42,160,120"], ckpts) == 2


def test_shard_input_and_onnx_backend(right_hand, ckpts, tmp_path):
    from glovelabel.shards import ShardMeta, ShardWriter

    depth, mask, intr, _ = right_hand
    meta = ShardMeta(recording_id="r", subject_id="s", source_file="x", source_sha256="", intrinsics=intr)
    with ShardWriter(tmp_path / "r-00000.h5", meta, color_format="none") as w:
        for i in range(2):
            w.append(depth, (mask * 2).astype(np.uint8), None, source_index=10 + i, timestamp=i / 30)
    outs = {}
    for backend in ("torch", "onnx"):
        out = tmp_path / backend
        assert _demo([tmp_path / "r-00000.h5", "-o", out, "--backend", backend, "--no-video"], ckpts) == 0
        outs[backend] = read_jsonl(out / "joints.jsonl")
        assert not (out / "overlay.mp4").exists()
    assert [r["frame"] for r in outs["torch"]] == [10, 11]
    for a, b in zip(outs["torch"], outs["onnx"], strict=True):
        assert a["failure"] == b["failure"] and len(a["hands"]) == len(b["hands"])
        for ha, hb in zip(a["hands"], b["hands"], strict=True):
            assert np.abs(np.array(ha["joints_mm"]) - np.array(hb["joints_mm"])).max() < 0.05


def test_bad_input_is_one_line(depth_folder, ckpts, tmp_path, capsys):
    def err(args, models=None):
        models = models or ckpts
        code = run_app(app, ["demo", *map(str, args), "--seg-model", str(models["seg"]), "--pose-model",
                             str(models["pose"]), "--quiet"])
        e = capsys.readouterr().err.strip()
        assert code == 2 and e.startswith("error:") and "\n" not in e and "Traceback" not in e
        return e

    assert "needs --intrinsics" in err([depth_folder, "-o", tmp_path / "a"])
    assert "--intrinsics must be fx,fy,cx,cy" in err([depth_folder, "-o", tmp_path / "a", "--intrinsics", "1,2"])
    swapped = {"seg": ckpts["pose"], "pose": ckpts["seg"]}
    assert "a pose checkpoint" in err([depth_folder, "-o", tmp_path / "b", "--intrinsics", "240,240,160,120"],
                                      swapped)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert "not a readable hpe_train checkpoint" in err([depth_folder, "-o", tmp_path / "c", "--intrinsics",
                                                         "240,240,160,120"], {"seg": bad, "pose": ckpts["pose"]})
    assert "no such file or folder" in err([tmp_path / "missing", "-o", tmp_path / "d"])
    assert "--backend must be one of" in err([depth_folder, "-o", tmp_path / "e", "--intrinsics",
                                              "240,240,160,120", "--backend", "tflite"])


def test_pso_estimator_in_the_demo(depth_folder, ckpts, tmp_path, capsys):
    base = ["demo", str(depth_folder), "--intrinsics", "241.42,241.42,160,120", "--seg-model", str(ckpts["seg"]),
            "--quiet", "--no-video", "--stills", "0"]
    out = tmp_path / "pso"
    assert run_app(app, [*base, "-o", str(out), "--estimator", "pso", "--max-frames", "2"]) == 0
    recs = read_jsonl(out / "joints.jsonl")
    assert [r["frame"] for r in recs] == [0, 1] and all(r["hands"] or r["failure"] for r in recs)
    s = json.loads((out / "summary.json").read_text())
    assert s["estimator"] == "pso" and s["models"]["pose"] == {"model": "pso", "preset": "refined"}
    capsys.readouterr()
    for extra, words in ((["--estimator", "pso", "--pose-model", str(ckpts["pose"])], "does not apply"),
                         (["--estimator", "magic"], "--estimator must be one of"),
                         (["--estimator", "pso", "--fit-preset", "x"], "--fit-preset must be one of")):
        assert run_app(app, [*base, "-o", str(tmp_path / "bad"), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not (tmp_path / "bad" / "joints.jsonl").exists()


def test_fit_command_on_a_depth_folder(depth_folder, ckpts, tmp_path, capsys):
    """`hpe-train fit` takes what the demo takes: HandSeg finds the hands, the fit (with the
    command's options) estimates them; joints.jsonl in the demo's layout, no video."""
    out = tmp_path / "fit"
    base = ["fit", str(depth_folder), "--seg-model", str(ckpts["seg"]), "--quiet"]
    assert run_app(app, [*base, "-o", str(out), "--intrinsics", "241.42,241.42,160,120", "--preset", "thesis",
                         "--iterations", "2"]) == 0
    recs = read_jsonl(out / "joints.jsonl")
    assert [r["frame"] for r in recs] == [0, 1, 2, 3] and all(r["hands"] or r["failure"] for r in recs)
    s = json.loads((out / "summary.json").read_text())
    assert s["estimator"] == "pso" and s["models"]["pose"] == {"model": "pso", "preset": "thesis"}
    assert not (out / "overlay.mp4").exists()
    capsys.readouterr()
    assert run_app(app, [*base, "-o", str(tmp_path / "bad")]) == 2  # a depth folder needs intrinsics
    err = capsys.readouterr().err.strip()
    assert "--intrinsics" in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_pso_estimator_on_a_segmented_hand_is_bounded(right_hand):
    """The PSO fitter behind the demo's pipeline (the true mask stands in for HandSeg)."""
    from hpe_train.fit.estimator import PSOEstimator
    from hpe_train.fit.run import make_config
    from hpe_train.infer.pipeline import Pipeline

    depth, mask, intr, joints = right_hand

    class TruthSeg:
        def predict(self, depth_m, postprocess="vote"):
            return np.where(mask, 2, 0).astype(np.uint8)

    r = Pipeline(TruthSeg(), PSOEstimator(make_config("refined", seed=0))).process(depth, intr)
    assert [h.hand for h in r.hands] == ["right"] and not r.failures
    err = np.linalg.norm(r.hands[0].joints_mm - joints, axis=1).mean()
    assert np.isfinite(err) and err < 25.0, err  # 14.9 mm when written
