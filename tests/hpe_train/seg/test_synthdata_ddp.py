"""Synthetic-study helpers (seed rectangles, ground-truth shards) and DDP training on Gloo."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from glovelabel.errors import InputError
from glovelabel.shards import Status, open_shard
from hpe_train.engine import load_checkpoint
from hpe_train.seg.synthdata import seed_rectangles, write_gt_shards


def _gt_file(path, labels):
    with h5py.File(path, "w") as f:
        f.attrs["schema"] = "glovelabel.synth_gt"
        f.create_dataset("labels", data=labels)
    return path


def test_seed_rectangles_best_frame_with_both_gloves_apart(tmp_path):
    lab = np.zeros((4, 48, 64), np.uint8)
    lab[0, 10:20, 5:15] = 1  # frame 0: left only
    lab[1, 10:20, 5:15] = 1  # frame 1: both, right glove small
    lab[1, 30:38, 40:50] = 2
    lab[2, 10:20, 5:15] = 1  # frame 2: both, larger, apart -> chosen
    lab[2, 30:40, 40:60] = 2
    lab[3, 10:30, 5:40] = 1  # frame 3: larger still, but the boxes overlap
    lab[3, 25:45, 30:60] = 2
    gt = _gt_file(tmp_path / "g.h5", lab)
    assert seed_rectangles(gt, min_pixels=50, margin_px=1) == (2, "4,9,12,12", "39,29,22,12")
    with pytest.raises(InputError, match="no frame shows both"):
        seed_rectangles(gt, min_pixels=1000)


def test_gt_shards_replace_labels_keep_depth(tmp_path, make_shard):
    src = make_shard(tmp_path / "auto" / "r.h5", "r", 4, 0, status=Status.UNREVIEWED)
    lab = np.zeros((4, 48, 64), np.uint8)
    lab[:, :5, :5] = 2
    out = write_gt_shards(tmp_path / "auto", _gt_file(tmp_path / "g.h5", lab), tmp_path / "gt")
    a, b = open_shard(src), open_shard(out[0])
    assert b.meta.recording_id == "r" and list(b.status) == [Status.ACCEPTED] * 4
    for i in range(4):
        np.testing.assert_array_equal(a.depth_raw(i), b.depth_raw(i))
        np.testing.assert_array_equal(b.labels(i), lab[i])


@pytest.mark.slow
def test_torchrun_two_process_gloo_training(tmp_path, blob_shards, repo_root):
    env = {**os.environ, "PYTHONPATH": str(repo_root), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "hpe_train.cli", "seg", "train", "--data", str(tmp_path / "shards"), "--out", str(tmp_path / "ddp"),
           "--val-recordings", "rec-c", "--epochs", "2", "--size", "64x48", "--batch-size", "4", "--workers", "0",
           "--device", "cpu", "--quiet"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    ck = load_checkpoint(tmp_path / "ddp" / "last.pt", restore_rng=False)
    assert ck["epoch"] == 2 and ck["config"]["world_size"] == 2
    rows = [json.loads(r) for r in (tmp_path / "ddp" / "metrics.jsonl").read_text().splitlines()]
    val = [r for r in rows if r["split"] == "val"]
    assert len(val) == 2 and all(np.isfinite(r["hand_f1"]) for r in val)
    # Validation counted every held-out pixel exactly once across the two ranks (8 frames of rec-c).
    assert all(r["pixels"] == 8 * 48 * 64 for r in val)
    assert out.stdout.count("trained handseg-8") == 1  # only rank 0 reports
