"""glovelabel.shards.validate: each check reports its problem."""

from __future__ import annotations

import h5py
from shard_helpers import H, W, make_frames, write_shard

from glovelabel.shards import validate_shard


def test_validator_finds_bad_labels_and_status(tmp_path):
    p = write_shard(tmp_path / "s.h5", make_frames(3))
    with h5py.File(p, "r+") as f:
        lab = f["labels"][1]
        lab[0, 0] = 7
        f["labels"][1] = lab
        f["status"][2] = 9
    problems = validate_shard(p)
    assert any("label values outside" in q and "frame 1" in q for q in problems)
    assert any("unknown status" in q and "frame 2" in q for q in problems)


def test_validator_finds_wrong_chunking(tmp_path):
    p = write_shard(tmp_path / "s.h5", make_frames(2))
    with h5py.File(p, "r+") as f:
        data = f["labels"][:]
        del f["labels"]
        f.create_dataset("labels", data=data, chunks=(2, H, W))
    assert any("one frame per chunk" in q for q in validate_shard(p))
