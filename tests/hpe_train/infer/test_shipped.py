"""The shipped models (models/) on real sensor files and on the bundled sample (slow).

Real files (../shared/data/real, none shows a hand): the demo must run without error and every
frame must either have hands or name its failure. The sample: both gloved hands are visible
in every frame; the shipped models must find them and the joints must stay within bounds of
the ground truth (the figures measured are in docs/models.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from glovelabel.cliutil import run_app
from hpe_train.cli import app
from hpe_train.infer.jsonl import read_jsonl
from hpe_train.infer.score import score
from hpe_train.infer.weights import DEFAULT_FILES, default_model

ROOT = Path(__file__).resolve().parents[3]
REAL = ROOT.parent / "shared" / "data" / "real"
if not REAL.is_dir():
    REAL = Path("/work/shared/data/real")
SAMPLE = ROOT / "datasets" / "sample"
# Bounds on the bundled sample, from the shipped models' measured figures (docs/models.md:
# detection 0.89 / 0.83, mean joint error 52 / 63 mm, centroid-aligned 30 / 33 mm) with margin.
DETECTION_MIN = 0.75
MEAN_ERROR_MAX_MM = 85.0
ALIGNED_ERROR_MAX_MM = 45.0
MODELS = ROOT / "models"

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not all((MODELS / f).is_file() for f in DEFAULT_FILES.values()),
                                 reason="models/ not built (make models)")]

REAL_INPUTS = [
    ("azure-kinect-pyk4a/recording.mkv", []),
    # Redwood / TUM folders carry no calibration: the datasets' published intrinsics.
    ("open3d-rgbd/redwood", ["--intrinsics", "525,525,319.5,239.5"]),
    ("open3d-rgbd/tum", ["--intrinsics", "517.3,516.5,318.6,255.3", "--depth-scale", "5000"]),
]


@pytest.mark.parametrize("rel, extra", REAL_INPUTS, ids=[r for r, _ in REAL_INPUTS])
def test_real_files_run_and_say_why_when_no_hand(rel, extra, tmp_path):
    if not (REAL / rel).exists():
        pytest.skip(f"{REAL / rel} not present")
    out = tmp_path / "out"
    assert run_app(app, ["demo", str(REAL / rel), "-o", str(out), "--quiet", "--stills", "1", *extra]) == 0
    recs = read_jsonl(out / "joints.jsonl")
    assert recs and all(r["hands"] or r["failure"] for r in recs)
    assert (out / "overlay.mp4").stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())["frames"] == len(recs)


def test_sample_hands_found_and_joints_bounded(tmp_path):
    out = tmp_path / "out"
    assert run_app(app, ["demo", str(SAMPLE / "sample.mov"), "-o", str(out), "--quiet", "--no-video"]) == 0
    s = score(out / "joints.jsonl", SAMPLE / "sample.gt.h5")
    for side in ("left", "right"):
        v = s[side]
        assert v["visible_frames"] == 75
        assert v["detection_rate"] >= DETECTION_MIN, (side, v)
        assert v["mean_joint_error_mm"] <= MEAN_ERROR_MAX_MM, (side, v)
        assert v["centroid_aligned_error_mm"] <= ALIGNED_ERROR_MAX_MM, (side, v)


def test_shipped_pose_beats_the_mean_pose_on_exact_masks():
    """The pose network alone, on the sample's scene (tools/make_sample.py: easy, seed 7) at
    320x240 with the renderer's exact hand masks: its centroid-aligned error is below that of the
    mean pose of the very frames it is scored on (measured 22 / 26 mm against 24 / 34 mm)."""
    import numpy as np

    from glovelabel.synth.scene import DEFAULT_INTRINSICS, SyntheticSequence
    from hpe_train.infer.pose import NetworkPoseEstimator

    intr = DEFAULT_INTRINSICS.resized(320, 240)
    seq = SyntheticSequence("easy", 7, 75, intr)
    est = NetworkPoseEstimator(default_model("pose"), threads=1)
    for side, lab in (("left", 1), ("right", 2)):
        pred, true = [], []
        for i in range(0, 75, 3):
            f = seq.frame(i)
            e = est.estimate(f.depth, f.labels == lab, intr, side)
            if e.failure is None:
                pred.append(e.joints_mm - e.joints_mm.mean(0))
                g = f.joints[side] * 1000.0
                true.append(g - g.mean(0))
        assert len(pred) >= 15, side
        pred, true = np.asarray(pred), np.asarray(true)
        err = np.linalg.norm(pred - true, axis=2).mean()
        base = np.linalg.norm(true.mean(0) - true, axis=2).mean()
        assert np.isfinite(err) and err < base, (side, err, base)
