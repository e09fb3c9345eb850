"""Shard codec: round trips, chunking, completeness marker, schema checks, review edits."""

from __future__ import annotations

import pickle
from dataclasses import replace

import h5py
import numpy as np
import pytest

from glovelabel.camera import Intrinsics
from glovelabel.errors import ShardError
from glovelabel.shards import (
    DEFAULT_COMPRESSION,
    SCHEMA,
    SCHEMA_VERSION,
    FrameEncoder,
    ShardMeta,
    ShardWriter,
    Status,
    open_shard,
    partial_path,
    shard_name,
    validate_shard,
)

H, W = 48, 64


def _meta(rec="rec01", subj="alice", seg=0) -> ShardMeta:
    return ShardMeta(recording_id=rec, subject_id=subj, source_file="/data/rec01.mkv", source_sha256="ab" * 32,
                     intrinsics=Intrinsics(60.0, 61.0, 31.5, 23.5, W, H), depth_unit_m=0.001,
                     depth_range_m=(0.15, 1.5), colour_model={"left": {"h": [100, 130]}, "right": {"h": [170, 10]}},
                     params={"median": 5}, segment_index=seg, source_frame_range=(10, 30))


def _frames(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        depth = rng.uniform(0.2, 1.4, (H, W)).astype(np.float32)
        depth[rng.random((H, W)) < 0.1] = np.nan
        labels = rng.integers(0, 3, (H, W), dtype=np.uint8)
        # Smooth colour so JPEG error stays small and the tolerance below is meaningful.
        yy, xx = np.mgrid[:H, :W]
        base = rng.integers(40, 200, 3)
        color = np.clip(base + np.stack([xx, yy, xx + yy], -1), 0, 255).astype(np.uint8)
        out.append((depth, labels, color))
    return out


def _write(path, frames, color_format="jpeg", compression="lzf", statuses=None):
    with ShardWriter(path, _meta(), color_format=color_format, compression=compression) as w:
        for k, (d, lab, c) in enumerate(frames):
            w.append(d, lab, c, source_index=10 + k, timestamp=0.5 + k / 30,
                     status=statuses[k] if statuses else Status.UNREVIEWED)
    return path


@pytest.mark.parametrize("color_format,compression", [("jpeg", "deflate"), ("jpeg", "lzf"), ("raw", "gzip-1"),
                                                      ("raw", "none"), ("raw", "deflate")])
def test_round_trip_every_field(tmp_path, color_format, compression):
    frames = _frames(5)
    statuses = [Status.UNREVIEWED, Status.ACCEPTED, Status.REJECTED, Status.EDITED, Status.ACCEPTED]
    p = _write(tmp_path / "s.h5", frames, color_format, compression, statuses)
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


def test_meta_round_trip(tmp_path):
    p = _write(tmp_path / "s.h5", _frames(2))
    m = open_shard(p).meta
    want = _meta()
    for name in ("recording_id", "subject_id", "source_file", "source_sha256", "intrinsics", "depth_unit_m",
                 "depth_range_m", "colour_model", "params", "tool_version", "created", "height", "width",
                 "segment_index", "source_frame_range"):
        assert getattr(m, name) == getattr(want, name), name
    with h5py.File(p) as f:
        assert f.attrs["schema"] == SCHEMA and int(f.attrs["schema_version"]) == SCHEMA_VERSION
        assert int(f.attrs["complete"]) == 1


def test_one_frame_per_chunk_and_random_access(tmp_path):
    p = _write(tmp_path / "s.h5", _frames(6), color_format="raw")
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
    p = _write(tmp_path / "s.h5", _frames(3))
    with h5py.File(p) as f:
        assert f["color"].chunks == (1,)
        assert f.attrs["color_format"] == "jpeg"


def test_exception_inside_with_discards_and_keeps_old_file(tmp_path):
    p = tmp_path / "s.h5"
    _write(p, _frames(2))
    before = p.read_bytes()
    with pytest.raises(RuntimeError):
        with ShardWriter(p, _meta(), overwrite=True) as w:
            d, lab, c = _frames(1)[0]
            w.append(d, lab, c, 10, 0.0)
            raise RuntimeError("killed")
    assert p.read_bytes() == before
    assert not partial_path(p).exists()


def test_refuses_to_overwrite_without_flag(tmp_path):
    p = _write(tmp_path / "s.h5", _frames(1))
    with pytest.raises(ShardError, match="already exists"):
        ShardWriter(p, _meta())


def test_partial_file_left_by_killed_writer_is_incomplete(tmp_path):
    p = tmp_path / "s.h5"
    w = ShardWriter(p, _meta())
    d, lab, c = _frames(1)[0]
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
    p = _write(tmp_path / "s.h5", _frames(1))
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(ShardError, match="schema_version"):
        open_shard(p)


def test_validator_finds_bad_labels_and_status(tmp_path):
    p = _write(tmp_path / "s.h5", _frames(3))
    with h5py.File(p, "r+") as f:
        lab = f["labels"][1]
        lab[0, 0] = 7
        f["labels"][1] = lab
        f["status"][2] = 9
    problems = validate_shard(p)
    assert any("label values outside" in q and "frame 1" in q for q in problems)
    assert any("unknown status" in q and "frame 2" in q for q in problems)


def test_validator_finds_wrong_chunking(tmp_path):
    p = _write(tmp_path / "s.h5", _frames(2))
    with h5py.File(p, "r+") as f:
        data = f["labels"][:]
        del f["labels"]
        f.create_dataset("labels", data=data, chunks=(2, H, W))
    assert any("one frame per chunk" in q for q in validate_shard(p))


def test_set_status_and_labels_persist_after_reopen(tmp_path):
    frames = _frames(3)
    p = _write(tmp_path / "s.h5", frames)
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


def test_append_rejects_bad_frames(tmp_path):
    d, lab, c = _frames(1)[0]
    with ShardWriter(tmp_path / "s.h5", _meta()) as w:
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
    d, lab, c = _frames(1)[0]
    raw = np.arange(H * W, dtype=np.uint16).reshape(H, W)
    with ShardWriter(tmp_path / "a.h5", replace(_meta(), source_frame_range=(0, 0)), color_format="none") as w:
        w.append(raw, lab, None, 3, 0.1)
    s = open_shard(tmp_path / "a.h5")
    assert np.array_equal(s.depth_raw(0), raw) and not s.has_color
    assert np.isnan(s.depth(0)[0, 0]) and s.depth(0)[0, 1] == pytest.approx(0.001)
    with pytest.raises(ShardError, match="no colour"):
        s.color(0)
    with ShardWriter(tmp_path / "empty.h5", _meta()):
        pass
    assert open_shard(tmp_path / "empty.h5").n_frames == 0
    assert validate_shard(tmp_path / "empty.h5") == []


def test_pickle_reopens_lazily(tmp_path):
    frames = _frames(2)
    s = open_shard(_write(tmp_path / "s.h5", frames))
    s.labels(0)
    t = pickle.loads(pickle.dumps(s))
    assert t._f is None
    assert np.array_equal(t.labels(1), frames[1][1])


def test_status_parsing_and_shard_name():
    assert Status.parse_list("accepted, edited,accepted") == [Status.ACCEPTED, Status.EDITED]
    with pytest.raises(ValueError, match="unknown status"):
        Status.parse("maybe")
    assert shard_name("rec01", 7) == "rec01-00007.h5"


def test_manifest_and_load_shards(tmp_path):
    from glovelabel.manifest import MANIFEST_NAME, build_manifest, expand_shard_paths, load_shards, write_manifest

    ds = tmp_path / "ds"
    (ds / "sub").mkdir(parents=True)
    _write(ds / "b.h5", _frames(2), statuses=[Status.ACCEPTED, Status.REJECTED])
    _write(ds / "sub" / "a.h5", _frames(3))
    partial_path(ds / "c.h5").write_bytes(b"left by a killed ingest")
    shards = load_shards(ds)
    assert [s.path.name for s in shards] == ["b.h5", "a.h5"]  # sorted by path: ds/b.h5 < ds/sub/a.h5
    m = build_manifest([s.path for s in shards], root=ds, sha256=True)
    assert [e["file"] for e in m["shards"]] == ["b.h5", "sub/a.h5"]
    assert m["totals"]["frames"] == 5 and m["totals"]["status"]["accepted"] == 1
    assert m["shards"][0]["subject_id"] == "alice" and len(m["shards"][0]["sha256"]) == 64
    out = write_manifest(ds)
    assert out == ds / MANIFEST_NAME
    # The manifest file names exactly its shards; the directory names all of them.
    _write(ds / "extra.h5", _frames(1))
    assert [p.name for p in expand_shard_paths([out])] == ["b.h5", "a.h5"]
    assert [p.name for p in expand_shard_paths([ds])] == ["b.h5", "extra.h5", "a.h5"]
    assert [p.name for p in expand_shard_paths([out, ds / "extra.h5", ds / "b.h5"])] == ["b.h5", "extra.h5", "a.h5"]
    (ds / "b.h5").unlink()
    with pytest.raises(ShardError, match="listed in .*manifest.json but missing"):
        load_shards(out)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ShardError, match="no shards"):
        load_shards(tmp_path / "empty")
    with pytest.raises(ShardError, match="no such"):
        load_shards([tmp_path / "nope"])


def test_review_edits_survive_a_killed_reviewer(tmp_path):
    import subprocess
    import sys

    p = _write(tmp_path / "s.h5", _frames(3))
    # The reviewer process dies (os._exit: no close, no atexit) right after its edits.
    code = (f"import os, numpy as np; from glovelabel.shards import open_shard; s = open_shard({str(p)!r}, 'r+'); "
            f"s.set_status(0, 'rejected'); s.set_labels(2, np.full(({H}, {W}), 1, np.uint8)); os._exit(9)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 9
    assert validate_shard(p) == []
    s = open_shard(p)
    assert s.status.tolist() == [int(Status.REJECTED), int(Status.UNREVIEWED), int(Status.EDITED)]
    assert np.all(s.labels(2) == 1)


def test_reading_a_frame_touches_only_its_chunk(tmp_path):
    frames = _frames(4)
    p = _write(tmp_path / "s.h5", frames, color_format="raw")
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


def test_writer_refuses_mismatched_intrinsics(tmp_path):
    m = ShardMeta("r", "s", "", "", Intrinsics(60.0, 60.0, 32.0, 24.0, 2 * W, 2 * H), height=H, width=W)
    with pytest.raises(ShardError, match="intrinsics are for 128x96 but frames are 64x48"):
        ShardWriter(tmp_path / "s.h5", m)
    assert list(tmp_path.iterdir()) == []


def test_default_deflate_chunks_are_plain_zlib_one_frame_each(tmp_path):
    """The writer compresses chunks itself; they must be what HDF5's own deflate filter reads."""
    import zlib

    assert DEFAULT_COMPRESSION == "deflate"
    frames = _frames(3)
    p = tmp_path / "s.h5"
    with ShardWriter(p, _meta()) as w:
        for k, (d, lab, c) in enumerate(frames):
            w.append(d, lab, c, 10 + k, 0.0)
    with h5py.File(p) as f:  # plain h5py, no glovelabel code on the read side
        dd, ll = f["depth"], f["labels"]
        assert dd.compression == "gzip" and not dd.shuffle and dd.chunks == (1, H, W)
        for k, (d, lab, _) in enumerate(frames):
            np.testing.assert_array_equal(ll[k], lab)
            raw = dd[k]
            assert raw.dtype == np.uint16 and np.array_equal(raw == 0, np.isnan(d))
            mask, chunk = dd.id.read_direct_chunk((k, 0, 0))
            assert mask == 0 and np.array_equal(np.frombuffer(zlib.decompress(chunk), np.uint16).reshape(H, W), raw)
            assert len(chunk) < raw.nbytes
    assert validate_shard(p) == []


def test_deflate_with_stdlib_zlib_when_isal_is_missing(tmp_path, monkeypatch):
    import zlib

    import glovelabel.shards as shards

    monkeypatch.setattr(shards, "_deflate", lambda b: zlib.compress(b, 1))
    frames = _frames(2, seed=3)
    p = _write(tmp_path / "s.h5", frames, compression="deflate")
    s = open_shard(p)
    for k, (d, lab, _) in enumerate(frames):
        assert np.array_equal(s.labels(k), lab) and np.array_equal(np.isnan(s.depth(k)), np.isnan(d))
    assert validate_shard(p) == []


@pytest.mark.parametrize("have_simplejpeg", [True, False])
def test_review_jpeg_from_i420_planes_or_rgb_fallback(tmp_path, monkeypatch, have_simplejpeg):
    import cv2

    import glovelabel.shards as shards

    if not have_simplejpeg:
        monkeypatch.setattr(shards, "_simplejpeg", lambda: None)
    elif shards._simplejpeg() is None:
        pytest.skip("simplejpeg not installed")
    d, lab, rgb = _frames(1, seed=4)[0]
    rgb = cv2.GaussianBlur(rgb, (9, 9), 3)  # camera-like content, so the JPEG error is small
    i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
    rgb = cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)  # the colour as a reader would give it
    enc = FrameEncoder(*d.shape)
    e = enc.encode(d, lab, rgb, 0, 0.0, color_i420=i420)
    assert (shards.encode_jpeg_i420(i420) is not None) == have_simplejpeg
    assert cv2.PSNR(shards.decode_jpeg(e.color), rgb) > 35
    bad = enc.encode(d, lab, rgb, 0, 0.0, color_i420=i420[:-2])  # wrong layout: encoded from RGB
    assert np.array_equal(bad.color, shards.encode_jpeg(rgb))
    # the planes alone (a reader with color_rgb off): the same JPEG
    assert np.array_equal(enc.encode(d, lab, None, 0, 0.0, color_i420=i420).color, e.color)
    with pytest.raises(ShardError, match="colour must be"):
        enc.encode(d, lab, None, 0, 0.0, color_i420=i420[:-2])


def test_frames_encoded_on_worker_threads_then_appended(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    frames = _frames(6, seed=4)
    p = tmp_path / "s.h5"
    with ShardWriter(p, _meta()) as w, ThreadPoolExecutor(3) as pool, ThreadPoolExecutor(1) as jpeg:
        # half the frames leave their JPEG pending: append_encoded must wait for it
        jobs = [pool.submit(w.encoder.encode, d, lab, c, 10 + k, k / 30, jpeg_pool=jpeg, wait_jpeg=k % 2 == 0)
                for k, (d, lab, c) in enumerate(frames)]
        for j in jobs:
            w.append_encoded(j.result())
    ref = _write(tmp_path / "ref.h5", frames, compression="deflate")
    a, b = open_shard(p), open_shard(ref)
    for k in range(6):
        assert np.array_equal(a.depth_raw(k), b.depth_raw(k)) and np.array_equal(a.labels(k), b.labels(k))
        assert np.array_equal(a.color(k), b.color(k))
    assert a.source_index.tolist() == list(range(10, 16))


def test_append_encoded_refuses_frames_of_other_settings(tmp_path):
    d, lab, c = _frames(1)[0]
    other = FrameEncoder(H, W, compression="lzf")
    with ShardWriter(tmp_path / "s.h5", _meta()) as w:
        with pytest.raises(ShardError, match="encoded for"):
            w.append_encoded(other.encode(d, lab, c, 10, 0.0))
        with pytest.raises(ShardError, match="source_frame_range"):
            w.append_encoded(w.encoder.encode(d, lab, c, 99, 0.0))
        with pytest.raises(ShardError, match="label values"):
            w.encoder.encode(d, lab + 3, c, 10, 0.0, where=tmp_path / "s.h5")
    assert open_shard(tmp_path / "s.h5").n_frames == 0


@pytest.mark.parametrize("same_image", [False, True])
def test_jpeg_colour_written_in_batches_reads_back_frame_by_frame(tmp_path, same_image):
    # 37 frames: two full batches of 16 plus a short last one; identical images give JPEGs of
    # equal length, which h5py would otherwise read as one 2-D array
    from glovelabel.shards import _COLOR_BATCH, decode_jpeg, encode_jpeg

    frames = _frames(37, seed=3)
    if same_image:
        frames = [(d, lab, frames[0][2]) for d, lab, _ in frames]
    m = replace(_meta(), source_frame_range=(0, 0))
    with ShardWriter(tmp_path / "c.h5", m, compression=DEFAULT_COMPRESSION) as w:
        for k, (d, lab, c) in enumerate(frames):
            w.append(d, lab, c, source_index=k, timestamp=k / 30)
    assert len(frames) > 2 * _COLOR_BATCH
    with open_shard(tmp_path / "c.h5") as sh:
        assert len(sh) == 37 and validate_shard(tmp_path / "c.h5") == []
        for k, (_, lab, c) in enumerate(frames):
            np.testing.assert_array_equal(sh.color(k), decode_jpeg(encode_jpeg(c)))
            np.testing.assert_array_equal(sh.labels(k), lab)


def test_video_to_full_range_matches_the_bt601_formula():
    import glovelabel.shards as shards

    v = np.arange(256, dtype=np.uint8)
    i420 = np.tile(v, (6, 1))  # 4 rows of Y, 2 rows of chroma, every value in each
    y, cu, cv = shards._full_range(i420[:4], i420[4:5], i420[5:])
    assert np.array_equal(cu, cv)
    c = cu
    want_y = np.clip(np.round((v - 16.0) * 255 / 219), 0, 255)
    want_c = np.clip(np.round((v - 128.0) * 255 / 224 + 128), 0, 255)
    assert np.array_equal(y[0], want_y) and np.array_equal(c[0], want_c)


def test_source_jpeg_is_stored_unchanged_and_counted(tmp_path):
    import h5py

    import glovelabel.shards as shards

    frames = _frames(3, seed=5)
    src = shards.encode_jpeg(frames[0][2], 80)
    p = tmp_path / "s.h5"
    with ShardWriter(p, _meta()) as w:
        for k, (d, lab, rgb) in enumerate(frames):
            jpeg = src.tobytes() if k == 0 else (b"not a jpeg" if k == 1 else None)
            w.append_encoded(w.encoder.encode(d, lab, rgb, 10 + k, 0.0, color_jpeg=jpeg))
    with h5py.File(p) as f:
        assert f["color"][0].tobytes() == src.tobytes()  # the source's bytes, not re-encoded at 95
        assert f["color"].attrs["n_source_jpeg"] == 1  # bytes that are no JPEG were encoded instead
    assert validate_shard(p) == []


@pytest.mark.parametrize("discard", [False, True])
def test_background_sync_of_the_partial_file(tmp_path, monkeypatch, discard):
    import os
    import threading

    import glovelabel.shards as shards

    if not shards._BACKGROUND_SYNC:
        pytest.skip("no os.fdatasync here")
    synced, seen = [], threading.Event()
    real = os.fdatasync

    def counting(fd):
        synced.append(os.fstat(fd).st_ino)
        real(fd)
        seen.set()

    monkeypatch.setattr(os, "fdatasync", counting)
    monkeypatch.setattr(shards, "_WRITEBACK_BYTES", 1)  # a sync after every frame
    p = tmp_path / "s.h5"
    frames = _frames(2)
    w = ShardWriter(p, _meta())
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


def test_close_async_commits_on_the_executor(tmp_path, monkeypatch):
    import os
    from concurrent.futures import ThreadPoolExecutor

    frames = _frames(3)
    p = tmp_path / "s.h5"
    w = ShardWriter(p, _meta())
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
    w = ShardWriter(q, _meta())
    w.append(*frames[0], 10, 0.0)

    def boom(a, b):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", boom)
    with ThreadPoolExecutor(1) as ex:
        fut = w.close_async(ex)
        with pytest.raises(OSError, match="disk gone"):
            fut.result()
    assert not q.exists() and not partial_path(q).exists()


def test_update_meta_before_close(tmp_path):
    p = tmp_path / "s.h5"
    w = ShardWriter(p, replace(_meta(), source_sha256=""))
    w.append(*_frames(1)[0], 10, 0.0)
    w.update_meta(source_sha256="cd" * 32)
    w.close()
    with pytest.raises(ShardError, match="after close"):
        w.update_meta(source_sha256="ef" * 32)
    with open_shard(p) as sh:
        assert sh.meta.source_sha256 == "cd" * 32 and sh.meta.recording_id == "rec01"
    assert validate_shard(p) == []
