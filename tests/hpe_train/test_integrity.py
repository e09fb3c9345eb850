"""Issue 18 on the hpe-train side: an incomplete shard set is refused for training and
evaluation unless allowed, out-of-range labels and checkpoints of the other task are one line,
a checkpoint that cannot be written leaves the previous one."""

from __future__ import annotations

import errno
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from glovelabel.camera import Intrinsics
from glovelabel.cliutil import run_app
from glovelabel.errors import ShardError, TrainingError
from glovelabel.shards import ShardMeta, ShardWriter, Status
from glovelabel.shards.complete import IncompleteSetError
from glovelabel.shards.schema import INGEST_PARAMS_SCHEMA
from hpe_train.engine import save_checkpoint
from hpe_train.models.registry import create_model
from hpe_train.seg.dataset import SegDataset, open_shards, select_frames

H, W = 48, 64


def _shard(path: Path, params: dict | None = None, n: int = 4) -> Path:
    meta = ShardMeta(recording_id=path.stem.split("-")[0], subject_id="s1", source_file="r.mkv", source_sha256="0" * 64,
                     intrinsics=Intrinsics(50.0, 50.0, W / 2, H / 2, W, H), params=params or {})
    rng = np.random.default_rng(0)
    with ShardWriter(path, meta, color_format="none") as w:
        for k in range(n):
            w.append(rng.uniform(0.4, 1.0, (H, W)).astype(np.float32), rng.integers(0, 3, (H, W), dtype=np.uint8),
                     None, source_index=k, timestamp=k / 30, status=Status.ACCEPTED)
    return path


def _hpe(argv, capsys):
    from hpe_train.cli import app

    code = run_app(app, [str(a) for a in argv])
    return code, capsys.readouterr()


def _ckpt(path: Path, name: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, model=create_model(name), optimizer=None, epoch=1, config={"model": name}, metrics={})
    return path


def test_training_refuses_ingest_shards_without_a_finished_run(tmp_path, capsys):
    d = tmp_path / "shards"
    _shard(d / "rec-00000.h5", {"schema": INGEST_PARAMS_SCHEMA})  # an ingest's shard, its run unfinished
    with pytest.raises(IncompleteSetError, match="rec.ingest.json: missing: the ingest of 'rec' did not finish"):
        open_shards([d])
    assert len(open_shards([d], allow_incomplete=True)) == 1
    assert "warning: training on an incomplete shard set" in capsys.readouterr().err
    code, io = _hpe(["seg", "train", "--data", d, "--out", tmp_path / "run", "--epochs", "1", "--quiet"], capsys)
    assert code == 2 and "incomplete shard set" in io.err and "--allow-incomplete" in io.err
    assert not (tmp_path / "run").exists() and not list(tmp_path.glob(".run.lock"))


def test_a_label_value_outside_0_2_names_the_shard_also_from_a_worker(tmp_path):
    p = _shard(tmp_path / "bad.h5")
    with h5py.File(p, "r+") as f:
        lab = f["labels"][1]
        lab[0, 0] = 7
        f["labels"][1] = lab
    shards = open_shards([p])
    ds = SegDataset(shards, select_frames(shards), size=(W, H))
    with pytest.raises(ShardError, match=r"bad.h5: frame 1: label value 7 outside 0-2"):
        ds[1]
    # through a DataLoader worker (how training reads): the same one line, not a worker traceback
    loader = torch.utils.data.DataLoader(ds, batch_size=4, num_workers=1)
    with pytest.raises(ShardError) as e:
        next(iter(loader))
    assert str(e.value) == f"{p}: frame 1: label value 7 outside 0-2 (0 background, 1 left, 2 right); " \
                           "glovelabel validate lists every such frame"


def test_checkpoints_of_the_other_task_are_one_line_in_every_command(tmp_path, capsys):
    _ckpt(tmp_path / "seg" / "last.pt", "handseg-8")
    pose = _ckpt(tmp_path / "pose" / "last.pt", "crossinfomobilenet-640")
    d = tmp_path / "shards"
    _shard(d / "a.h5")
    code, io = _hpe(["seg", "eval", "--checkpoint", pose, "--data", d, "--out", tmp_path / "ev", "--quiet"], capsys)
    assert code == 2 and "a pose checkpoint (crossinfomobilenet-640), not a segmentation (HandSeg) one" in io.err
    code, io = _hpe(["seg", "export", "--checkpoint", pose, "--out", tmp_path / "x.onnx"], capsys)
    assert code == 2 and "a pose checkpoint" in io.err and not (tmp_path / "x.onnx").exists()
    code, io = _hpe(["pose", "eval", tmp_path / "seg"], capsys)
    assert code == 2 and "a segmentation (HandSeg) checkpoint (handseg-8), not a pose one" in io.err
    assert "Traceback" not in io.err
    run = tmp_path / "pose"  # a pose run's folder given to the seg report
    (run / "config.json").write_text(json.dumps({"model": "crossinfomobilenet-640"}))
    (run / "metrics.jsonl").write_text(json.dumps({"step": 1, "split": "train", "loss": 1.0}) + "\n")
    code, io = _hpe(["seg", "report", run], capsys)
    assert code == 2 and "a pose run (model crossinfomobilenet-640), not a `seg train` run" in io.err


def test_a_checkpoint_that_cannot_be_written_keeps_the_previous_one(tmp_path, monkeypatch):
    path = _ckpt(tmp_path / "last.pt", "handseg-8")
    before = path.read_bytes()
    real = Path.write_bytes

    def full(self, data):
        if self.name.startswith(".last.pt."):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", full)
    with pytest.raises(TrainingError, match=r"last.pt: cannot write the checkpoint \(no space left on the device\); "
                                            "the previous one, if any, is unchanged"):
        _ckpt(path, "handseg-8")
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]


def test_run_and_output_folders_through_a_file_are_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    d = tmp_path / "shards"
    _shard(d / "a.h5")
    code, io = _hpe(["seg", "train", "--data", d, "--out", blocker / "run", "--epochs", "1", "--quiet"], capsys)
    assert code == 2 and "Traceback" not in io.err and len(io.err.strip().splitlines()) == 1
    assert "not a directory" in io.err
    from hpe_train.synth_msra import write_msra_dataset

    write_msra_dataset(tmp_path / "msra", subjects=1, gestures=1, frames=2, seed=0, progress=False)
    code, io = _hpe(["import-msra", tmp_path / "msra", "-o", blocker / "msra", "--no-progress"], capsys)
    assert code == 2 and "Traceback" not in io.err
    assert io.err.strip().splitlines()[-1] == f"error: {blocker / 'msra'}: a path component is not a directory"
