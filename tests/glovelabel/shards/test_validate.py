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


def test_validator_reports_every_broken_part_once(tmp_path):
    p = write_shard(tmp_path / "s.h5", make_frames(3))
    with h5py.File(p, "r+") as f:
        f.attrs["n_frames"] = 5
        f.attrs["depth_unit_m"] = -1.0
        del f["depth"].attrs["depth_unit_m"]
        f["source_index"][0] = 99
        del f["timestamp"]
        c = f["color"][1]
        f["color"][1] = c[:-2]  # truncated JPEG: no EOI marker
    problems = validate_shard(p)
    assert problems == [
        "depth_unit_m must be positive, got -1.0",
        "metadata was altered after writing: the root attributes (intrinsics, depth unit, source, parameters, "
        "...) do not match meta_sha256",
        "'depth' lacks the depth_unit_m attribute",
        "n_frames attribute 5 != 3 stored frames",
        "missing dataset 'timestamp'",
        "source_index spans [11, 99] outside source_frame_range [10, 30)",
        "source_index is not strictly increasing: frame 1 decreases (99 then 11)",
        "1 colour image(s) are not JPEG data (first: frame 1)",
        "1 colour JPEG(s) do not match their checksum (first: frame 1): the bytes changed after writing",
    ]


def test_validator_stops_at_the_header_and_without_frame_datasets(tmp_path):
    p = write_shard(tmp_path / "s.h5", make_frames(1))
    with h5py.File(p, "r+") as f:
        del f["depth"], f["labels"]
    assert validate_shard(p) == ["missing dataset 'depth'", "missing dataset 'labels'"]
    with h5py.File(p, "r+") as f:
        del f.attrs["subject_id"]
    assert validate_shard(p)[0].startswith("malformed metadata (KeyError")
    with h5py.File(p, "r+") as f:
        f.attrs["complete"] = 0
    assert validate_shard(p) == ["incomplete shard (writer did not finish; 'complete' attribute is not 1)"]
    assert validate_shard(tmp_path / "missing.h5") == ["no such shard file"]
