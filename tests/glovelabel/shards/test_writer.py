"""glovelabel.shards.writer: chunking, completeness marker, discarding, bad frames, close."""

from __future__ import annotations

from dataclasses import replace

import h5py
import numpy as np
import pytest
from shard_helpers import H, W, make_frames, make_meta, write_shard

from glovelabel.camera import Intrinsics
from glovelabel.errors import ShardError
from glovelabel.shards import (
    DEFAULT_COMPRESSION,
    ShardMeta,
    ShardWriter,
    open_shard,
    partial_path,
    validate_shard,
)


def test_one_frame_per_chunk_and_random_access(tmp_path):
    p = write_shard(tmp_path / "s.h5", make_frames(6), color_format="raw")
    with h5py.File(p) as f:
        assert f["depth"].chunks == (1, H, W)
        assert f["labels"].chunks == (1, H, W)
        assert f["color"].chunks == (1, H, W, 3)
        assert f["depth"].compression == "lzf"
        # Each frame lives in its own chunk: frame k's storage is exactly chunk k.
        for k in range(6):
            info = f["depth"].id.get_chunk_info_by_coord((k, 0, 0))
            assert info.chunk_offset == (k, 0, 0) and info.size > 0
        assert f["depth"].id.get_num_chunks() == 6


def test_jpeg_colour_chunked_per_frame(tmp_path):
    p = write_shard(tmp_path / "s.h5", make_frames(3))
    with h5py.File(p) as f:
        assert f["color"].chunks == (1,)
        assert f.attrs["color_format"] == "jpeg"


def test_exception_inside_with_discards_and_keeps_old_file(tmp_path):
    p = tmp_path / "s.h5"
    write_shard(p, make_frames(2))
    before = p.read_bytes()
    with pytest.raises(RuntimeError):
        with ShardWriter(p, make_meta(), overwrite=True) as w:
            d, lab, c = make_frames(1)[0]
            w.append(d, lab, c, 10, 0.0)
            raise RuntimeError("killed")
    assert p.read_bytes() == before
    assert not partial_path(p).exists()


def test_refuses_to_overwrite_without_flag(tmp_path):
    p = write_shard(tmp_path / "s.h5", make_frames(1))
    with pytest.raises(ShardError, match="already exists"):
        ShardWriter(p, make_meta())


def test_partial_file_left_by_killed_writer_is_incomplete(tmp_path):
    p = tmp_path / "s.h5"
    w = ShardWriter(p, make_meta())
    d, lab, c = make_frames(1)[0]
    w.append(d, lab, c, 10, 0.0)
    w._f.flush()  # simulate a kill: the partial file is on disk, close() never runs
    tmp = partial_path(p)
    assert tmp.exists() and not p.exists()
    problems = validate_shard(tmp)
    assert len(problems) == 1 and "incomplete" in problems[0]
    with pytest.raises(ShardError, match="incomplete") as ei:
        open_shard(tmp)
    assert str(tmp) in str(ei.value)
    w._discard()


def test_append_rejects_bad_frames(tmp_path):
    d, lab, c = make_frames(1)[0]
    with ShardWriter(tmp_path / "s.h5", make_meta()) as w:
        with pytest.raises(ShardError, match="depth shape"):
            w.append(d[:10], lab, c, 10, 0.0)
        with pytest.raises(ShardError, match="label values"):
            w.append(d, lab + 3, c, 10, 0.0)
        with pytest.raises(ShardError, match="colour"):
            w.append(d, lab, c[..., :2], 10, 0.0)
        with pytest.raises(ShardError, match=r"outside this segment's source_frame_range \[10, 30\)"):
            w.append(d, lab, c, 30, 0.0)
        w.append(d, lab, c, 10, 0.0)
    assert open_shard(tmp_path / "s.h5").n_frames == 1


def test_uint16_depth_passthrough_and_empty_shard(tmp_path):
    d, lab, c = make_frames(1)[0]
    raw = np.arange(H * W, dtype=np.uint16).reshape(H, W)
    with ShardWriter(tmp_path / "a.h5", replace(make_meta(), source_frame_range=(0, 0)), color_format="none") as w:
        w.append(raw, lab, None, 3, 0.1)
    s = open_shard(tmp_path / "a.h5")
    assert np.array_equal(s.depth_raw(0), raw) and not s.has_color
    assert np.isnan(s.depth(0)[0, 0]) and s.depth(0)[0, 1] == pytest.approx(0.001)
    with pytest.raises(ShardError, match="no colour"):
        s.color(0)
    with ShardWriter(tmp_path / "empty.h5", make_meta()):
        pass
    assert open_shard(tmp_path / "empty.h5").n_frames == 0
    assert validate_shard(tmp_path / "empty.h5") == []


def test_writer_refuses_mismatched_intrinsics(tmp_path):
    m = ShardMeta("r", "s", "", "", Intrinsics(60.0, 60.0, 32.0, 24.0, 2 * W, 2 * H), height=H, width=W)
    with pytest.raises(ShardError, match="intrinsics are for 128x96 but frames are 64x48"):
        ShardWriter(tmp_path / "s.h5", m)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("same_image", [False, True])
def test_jpeg_colour_written_in_batches_reads_back_frame_by_frame(tmp_path, same_image):
    # 37 frames: two full batches of 16 plus a short last one; identical images give JPEGs of
    # equal length, which h5py would otherwise read as one 2-D array
    from glovelabel.shards import decode_jpeg, encode_jpeg
    from glovelabel.shards.writer import _COLOR_BATCH

    frames = make_frames(37, seed=3)
    if same_image:
        frames = [(d, lab, frames[0][2]) for d, lab, _ in frames]
    m = replace(make_meta(), source_frame_range=(0, 0))
    with ShardWriter(tmp_path / "c.h5", m, compression=DEFAULT_COMPRESSION) as w:
        for k, (d, lab, c) in enumerate(frames):
            w.append(d, lab, c, source_index=k, timestamp=k / 30)
    assert len(frames) > 2 * _COLOR_BATCH
    with open_shard(tmp_path / "c.h5") as sh:
        assert len(sh) == 37 and validate_shard(tmp_path / "c.h5") == []
        for k, (_, lab, c) in enumerate(frames):
            np.testing.assert_array_equal(sh.color(k), decode_jpeg(encode_jpeg(c)))
            np.testing.assert_array_equal(sh.labels(k), lab)


def test_close_async_commits_on_the_executor(tmp_path, monkeypatch):
    import os
    from concurrent.futures import ThreadPoolExecutor

    frames = make_frames(3)
    p = tmp_path / "s.h5"
    w = ShardWriter(p, make_meta())
    for k, (d, lab, c) in enumerate(frames):
        w.append(d, lab, c, 10 + k, k / 30)
    with ThreadPoolExecutor(1) as ex:
        fut = w.close_async(ex)
        assert fut.result() == p
        assert w.close_async(ex).result() == p  # closed: nothing more to do
    assert p.exists() and not partial_path(p).exists() and validate_shard(p) == []
    assert len(open_shard(p)) == 3
    # a failing commit (the rename here) leaves neither file and raises from result()
    q = tmp_path / "t.h5"
    w = ShardWriter(q, make_meta())
    w.append(*frames[0], 10, 0.0)

    def boom(a, b):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", boom)
    with ThreadPoolExecutor(1) as ex:
        fut = w.close_async(ex)
        with pytest.raises(ShardError, match=r"cannot write the shard \(disk gone\)"):
            fut.result()
    assert not q.exists() and not partial_path(q).exists()


def test_update_meta_before_close(tmp_path):
    p = tmp_path / "s.h5"
    w = ShardWriter(p, replace(make_meta(), source_sha256=""))
    w.append(*make_frames(1)[0], 10, 0.0)
    w.update_meta(source_sha256="cd" * 32)
    w.close()
    with pytest.raises(ShardError, match="after close"):
        w.update_meta(source_sha256="ef" * 32)
    with open_shard(p) as sh:
        assert sh.meta.source_sha256 == "cd" * 32 and sh.meta.recording_id == "rec01"
    assert validate_shard(p) == []
