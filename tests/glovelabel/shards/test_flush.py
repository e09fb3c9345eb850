"""glovelabel.shards.flush: the partial file is synced in the background while it is written."""

from __future__ import annotations

import pytest
from shard_helpers import make_frames, make_meta

from glovelabel.shards import ShardWriter, open_shard, partial_path, validate_shard


@pytest.mark.parametrize("discard", [False, True])
def test_background_sync_of_the_partial_file(tmp_path, monkeypatch, discard):
    import os
    import threading

    import glovelabel.shards.flush as flush
    import glovelabel.shards.writer as writer

    if not flush.BACKGROUND_SYNC:
        pytest.skip("no os.fdatasync here")
    synced, seen = [], threading.Event()
    real = os.fdatasync

    def counting(fd):
        synced.append(os.fstat(fd).st_ino)
        real(fd)
        seen.set()

    monkeypatch.setattr(os, "fdatasync", counting)
    monkeypatch.setattr(writer, "_WRITEBACK_BYTES", 1)  # a sync after every frame
    p = tmp_path / "s.h5"
    frames = make_frames(2)
    w = ShardWriter(p, make_meta())
    fd = w._flusher.fd
    for k in range(5):
        d, lab, c = frames[k % 2]
        w.append(d, lab, c, 10 + k, 0.0)
    assert seen.wait(5)
    # on a descriptor of the partial file itself, from the flusher's thread (requests made
    # during a sync are merged: between 1 and 5 syncs for the 5 frames)
    assert 1 <= len(synced) <= 5 and set(synced) == {os.stat(partial_path(p)).st_ino}
    w._discard() if discard else w.close()
    assert w._flusher is None
    with pytest.raises(OSError):
        os.fstat(fd)  # closed with the shard
    assert p.exists() != discard and not partial_path(p).exists()
    if not discard:
        assert validate_shard(p) == [] and len(open_shard(p)) == 5
