"""glovelabel.shards.edit: a reviewed shard is a new shard written through ShardWriter and
renamed over the old one; everything the review did not change is copied exactly."""

import h5py
import numpy as np
import pytest

from glovelabel.errors import ShardError
from glovelabel.shards import ReviewChanges, Status, read_auto_labels, read_review_extras, rewrite_shard, validate_shard
from glovelabel.shards import edit as edit_mod


def _dump(path):
    with h5py.File(path) as f:
        return {k: (f[k][:] if k != "color" else [bytes(x) for x in f[k][:]]) for k in f}, dict(f.attrs)


def test_rewrite_applies_changes_and_copies_the_rest(shard):
    before, attrs = _dump(shard)
    new = np.zeros_like(before["labels"][2])
    new[5:10, 5:10] = 1
    ch = ReviewChanges(labels={2: new}, status={0: int(Status.ACCEPTED), 2: int(Status.EDITED), 3: int(Status.REJECTED)},
                       reason={3: 6})
    rewrite_shard(shard, ch)
    assert validate_shard(shard) == []
    after, attrs2 = _dump(shard)
    assert after["status"].tolist() == [1, 0, 3, 2, 0, 0, 0, 0]
    assert np.array_equal(after["labels"][2], new)
    keep = [k for k in range(8) if k != 2]
    assert np.array_equal(after["labels"][keep], before["labels"][keep])
    for k in ("depth", "source_index", "timestamp", "color"):
        assert np.array_equal(np.asarray(after[k], dtype=object), np.asarray(before[k], dtype=object)), k
    for k in ("recording_id", "source_sha256", "intrinsics", "params", "created", "compression", "color_format"):
        assert attrs2[k] == attrs[k], k
    ex = read_review_extras(shard)
    assert ex.reason.tolist()[3] == 6 and ex.auto_kept.tolist() == [0, 0, 1, 0, 0, 0, 0, 0]
    assert np.array_equal(read_auto_labels(shard, 2), before["labels"][2])
    assert read_auto_labels(shard, 1) is None
    # a second review keeps the first auto label and drops a reason once the frame is accepted
    rewrite_shard(shard, ReviewChanges(labels={2: np.zeros_like(new)}, status={3: int(Status.ACCEPTED)}))
    assert np.array_equal(read_auto_labels(shard, 2), before["labels"][2])
    assert read_review_extras(shard).reason[3] == 0
    assert [p.name for p in shard.parent.iterdir()] == [shard.name]


def test_a_failed_rewrite_leaves_the_old_shard(shard, monkeypatch):
    before, _ = _dump(shard)

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(edit_mod, "_add_review_datasets", boom)
    with pytest.raises(OSError):
        rewrite_shard(shard, ReviewChanges(status={0: 1}))
    after, _ = _dump(shard)
    assert after["status"].tolist() == before["status"].tolist()
    assert [p.name for p in shard.parent.iterdir()] == [shard.name]
    with pytest.raises(ShardError, match="outside 0..7"):
        rewrite_shard(shard, ReviewChanges(status={8: 1}))
    bad = np.full((96, 128), 3, np.uint8)
    with pytest.raises(ShardError, match="label values"):
        rewrite_shard(shard, ReviewChanges(labels={0: bad}))
    assert validate_shard(shard) == []
