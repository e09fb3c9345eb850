"""glovelabel.shards.reader: round trips, schema checks, review edits, lazy reopening, damaged chunks."""

from __future__ import annotations

import pickle

import h5py
import numpy as np
import pytest
from shard_helpers import H, W, make_frames, write_shard

from glovelabel.errors import ShardError
from glovelabel.shards import SCHEMA_VERSION, Status, open_shard, validate_shard


@pytest.mark.parametrize("color_format,compression", [("jpeg", "deflate"), ("jpeg", "lzf"), ("raw", "gzip-1"),
                                                      ("raw", "none"), ("raw", "deflate")])
def test_round_trip_every_field(tmp_path, color_format, compression):
    frames = make_frames(5)
    statuses = [Status.UNREVIEWED, Status.ACCEPTED, Status.REJECTED, Status.EDITED, Status.ACCEPTED]
    p = write_shard(tmp_path / "s.h5", frames, color_format, compression, statuses)
    s = open_shard(p)
    assert (s.n_frames, s.height, s.width) == (5, H, W)
    for k, (d, lab, c) in enumerate(frames):
        got = s.depth(k)
        assert got.dtype == np.float32 and got.shape == (H, W)
        assert np.array_equal(np.isnan(got), np.isnan(d))
        valid = ~np.isnan(d)
        assert np.max(np.abs(got[valid] - d[valid])) <= 0.0005 + 1e-6  # half a 1 mm step
        raw = s.depth_raw(k)
        assert raw.dtype == np.uint16 and np.all(raw[~valid] == 0) and np.all(raw[valid] > 0)
        assert np.array_equal(s.labels(k), lab)
        col = s.color(k)
        assert col.dtype == np.uint8 and col.shape == (H, W, 3)
        if color_format == "raw":
            assert np.array_equal(col, c)
        else:
            assert np.abs(col.astype(int) - c).mean() < 3.0
    assert s.status.tolist() == [int(v) for v in statuses]
    assert s.source_index.tolist() == [10, 11, 12, 13, 14]
    assert np.allclose(s.timestamps, 0.5 + np.arange(5) / 30)
    assert s.status_counts() == {"unreviewed": 1, "accepted": 2, "rejected": 1, "edited": 1}
    assert s.frames_with_status(["accepted", Status.EDITED]).tolist() == [1, 3, 4]
    assert validate_shard(p) == []


def test_wrong_schema_and_non_hdf5_rejected(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f.attrs["schema"] = "someone.else"
        f.attrs["schema_version"] = 1
    with pytest.raises(ShardError, match="wrong schema") as ei:
        open_shard(p)
    assert str(p) in str(ei.value)
    assert "wrong schema" in validate_shard(p)[0]
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(ShardError, match="not a readable HDF5"):
        open_shard(junk)
    with pytest.raises(ShardError, match="no such shard"):
        open_shard(tmp_path / "missing.h5")


def test_future_schema_version_rejected(tmp_path):
    p = write_shard(tmp_path / "s.h5", make_frames(1))
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(ShardError, match="schema_version"):
        open_shard(p)


def test_set_status_and_labels_persist_after_reopen(tmp_path):
    frames = make_frames(3)
    p = write_shard(tmp_path / "s.h5", frames)
    s = open_shard(p, "r+")
    s.set_status(0, "accepted")
    s.set_status(2, Status.REJECTED)
    new = np.zeros((H, W), np.uint8)
    new[5:10, 5:10] = 2
    s.set_labels(1, new)
    assert s.status.tolist() == [1, 3, 2]
    s.close()
    r = open_shard(p)
    assert r.status.tolist() == [int(Status.ACCEPTED), int(Status.EDITED), int(Status.REJECTED)]
    assert np.array_equal(r.labels(1), new)
    assert np.array_equal(r.labels(0), frames[0][1])
    with pytest.raises(ShardError, match="read-only"):
        r.set_status(0, Status.REJECTED)
    r.close()
    with pytest.raises(ShardError, match="label values"):
        open_shard(p, "r+").set_labels(0, np.full((H, W), 3, np.uint8))


def test_pickle_reopens_lazily(tmp_path):
    frames = make_frames(2)
    s = open_shard(write_shard(tmp_path / "s.h5", frames))
    s.labels(0)
    t = pickle.loads(pickle.dumps(s))
    assert t._f is None
    assert np.array_equal(t.labels(1), frames[1][1])


def test_review_edits_survive_a_killed_reviewer(tmp_path):
    import subprocess
    import sys

    p = write_shard(tmp_path / "s.h5", make_frames(3))
    # The reviewer process dies (os._exit: no close, no atexit) right after its edits.
    code = (f"import os, numpy as np; from glovelabel.shards import open_shard; s = open_shard({str(p)!r}, 'r+'); "
            f"s.set_status(0, 'rejected'); s.set_labels(2, np.full(({H}, {W}), 1, np.uint8)); os._exit(9)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 9
    assert validate_shard(p) == []
    s = open_shard(p)
    assert s.status.tolist() == [int(Status.REJECTED), int(Status.UNREVIEWED), int(Status.EDITED)]
    assert np.all(s.labels(2) == 1)


def test_reading_a_frame_touches_only_its_chunk(tmp_path):
    frames = make_frames(4)
    p = write_shard(tmp_path / "s.h5", frames, color_format="raw")
    with h5py.File(p) as f:
        info = f["labels"].id.get_chunk_info_by_coord((2, 0, 0))
    # Overwrite frame 2's compressed label chunk on disk with garbage.
    with open(p, "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(b"\xff" * info.size)
    s = open_shard(p)
    for k in (0, 1, 3):  # the other frames never read those bytes
        assert np.array_equal(s.labels(k), frames[k][1])
    with pytest.raises(ShardError, match="frame 2: 'labels' data unreadable"):
        s.labels(2)
    assert any("unreadable (first: frame 2)" in q for q in validate_shard(p))
