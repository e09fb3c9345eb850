"""`--data` takes what `glovelabel info` takes: a manifest.json names exactly the shards it lists."""

from __future__ import annotations

import json

import pytest

from glovelabel.atomic import write_json
from glovelabel.cliutil import run_app
from glovelabel.errors import ShardError, TrainingError
from glovelabel.manifest import MANIFEST_NAME, build_manifest
from hpe_train.cli import app
from hpe_train.engine import load_checkpoint
from hpe_train.seg.dataset import discover_shards, open_shards

SMALL = ["--size", "64x48", "--batch-size", "8", "--workers", "0", "--quiet", "--device", "cpu", "--threads", "1"]


def _manifest(path, shard_paths):
    write_json(path, build_manifest(shard_paths, root=path.parent))
    return path


def test_discover_shards_takes_a_manifest(blob_shards, tmp_path):
    a, b, c = blob_shards
    m = _manifest(a.parent / MANIFEST_NAME, [a, c])
    assert discover_shards([m]) == [a, c]
    assert [s.meta.recording_id for s in open_shards([m])] == ["rec-a", "rec-c"]
    assert discover_shards([m, b, a]) == [a, c, b]  # in the order given, each shard once
    assert discover_shards([a.parent]) == [a, b, c]  # the folder: every shard, whatever its manifest lists
    with pytest.raises(TrainingError, match="no shards given"):
        discover_shards([])
    c.unlink()
    with pytest.raises(ShardError, match="rec-c.h5: listed in .*manifest.json but missing"):
        discover_shards([m])


def test_train_and_eval_on_manifests_use_exactly_their_shards(blob_shards, tmp_path, capsys):
    a, b, c = blob_shards
    train_m = _manifest(a.parent / MANIFEST_NAME, [a, c])
    test_m = _manifest(tmp_path / "test.json", [b])
    run = tmp_path / "run"
    assert run_app(app, ["seg", "train", "--data", str(train_m), "--out", str(run), *SMALL, "--epochs", "1",
                         "--val-fraction", "0"]) == 0
    ck = load_checkpoint(run / "last.pt", restore_rng=False)
    assert ck["config"]["train_data"] == {"frames": 16, "shards": 2, "recordings": ["rec-a", "rec-c"]}
    rep = tmp_path / "eval"
    assert run_app(app, ["seg", "eval", "--checkpoint", str(run / "last.pt"), "--data", str(test_m),
                         "--out", str(rep), "--quiet", "--device", "cpu", "--samples", "1"]) == 0
    info = json.loads((rep / "report.json").read_text())["info"]
    assert info["frames"] == 8 and info["recordings"] == ["rec-b"] and info["overlap_with_training"] == []
    (tmp_path / "not-a-manifest.json").write_text("[]")
    assert run_app(app, ["seg", "train", "--data", str(tmp_path / "not-a-manifest.json"), "--out",
                         str(tmp_path / "r2"), *SMALL]) == 2
    err = capsys.readouterr().err
    assert "not-a-manifest.json: not a shard manifest" in err and len(err.strip().splitlines()) == 1


def test_eval_with_no_sample_frames_writes_a_report_without_the_picture(blob_shards, tmp_path):
    a, b, _c = blob_shards
    run = tmp_path / "run"
    assert run_app(app, ["seg", "train", "--data", str(a), "--out", str(run), *SMALL, "--epochs", "1",
                         "--val-fraction", "0"]) == 0
    rep = tmp_path / "eval"
    assert run_app(app, ["seg", "eval", "--checkpoint", str(run / "last.pt"), "--data", str(b),
                         "--out", str(rep), "--quiet", "--device", "cpu", "--samples", "0"]) == 0
    assert (rep / "report.json").is_file() and not (rep / "samples.png").exists()
    assert "Sample frames" not in (rep / "report.md").read_text()
