"""glovelabel.shards.encode: frames encoded on other threads, settings checked, source JPEG kept."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from shard_helpers import H, W, make_frames, make_meta, write_shard

from glovelabel.errors import ShardError
from glovelabel.shards import FrameEncoder, ShardWriter, open_shard, validate_shard


def test_frames_encoded_on_worker_threads_then_appended(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    frames = make_frames(6, seed=4)
    p = tmp_path / "s.h5"
    with ShardWriter(p, make_meta()) as w, ThreadPoolExecutor(3) as pool, ThreadPoolExecutor(1) as jpeg:
        # half the frames leave their JPEG pending: append_encoded must wait for it
        jobs = [pool.submit(w.encoder.encode, d, lab, c, 10 + k, k / 30, jpeg_pool=jpeg, wait_jpeg=k % 2 == 0)
                for k, (d, lab, c) in enumerate(frames)]
        for j in jobs:
            w.append_encoded(j.result())
    ref = write_shard(tmp_path / "ref.h5", frames, compression="deflate")
    a, b = open_shard(p), open_shard(ref)
    for k in range(6):
        assert np.array_equal(a.depth_raw(k), b.depth_raw(k)) and np.array_equal(a.labels(k), b.labels(k))
        assert np.array_equal(a.color(k), b.color(k))
    assert a.source_index.tolist() == list(range(10, 16))


def test_append_encoded_refuses_frames_of_other_settings(tmp_path):
    d, lab, c = make_frames(1)[0]
    other = FrameEncoder(H, W, compression="lzf")
    with ShardWriter(tmp_path / "s.h5", make_meta()) as w:
        with pytest.raises(ShardError, match="encoded for"):
            w.append_encoded(other.encode(d, lab, c, 10, 0.0))
        with pytest.raises(ShardError, match="source_frame_range"):
            w.append_encoded(w.encoder.encode(d, lab, c, 99, 0.0))
        with pytest.raises(ShardError, match="label values"):
            w.encoder.encode(d, lab + 3, c, 10, 0.0, where=tmp_path / "s.h5")
    assert open_shard(tmp_path / "s.h5").n_frames == 0


def test_source_jpeg_is_stored_unchanged_and_counted(tmp_path):

    import glovelabel.shards as shards

    frames = make_frames(3, seed=5)
    src = shards.encode_jpeg(frames[0][2], 80)
    p = tmp_path / "s.h5"
    with ShardWriter(p, make_meta()) as w:
        for k, (d, lab, rgb) in enumerate(frames):
            jpeg = src.tobytes() if k == 0 else (b"not a jpeg" if k == 1 else None)
            w.append_encoded(w.encoder.encode(d, lab, rgb, 10 + k, 0.0, color_jpeg=jpeg))
    with h5py.File(p) as f:
        assert f["color"][0].tobytes() == src.tobytes()  # the source's bytes, not re-encoded at 95
        assert f["color"].attrs["n_source_jpeg"] == 1  # bytes that are no JPEG were encoded instead
    assert validate_shard(p) == []
