"""Record3D .r3d archives built in the test with liblzfse."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from glovelabel.errors import RecordingError
from glovelabel.readers import open_recording

from .conftest import write_r3d


def test_read_upsampled_to_colour_grid(tmp_path):
    path = tmp_path / "take.r3d"
    truth = write_r3d(path, n=3)
    with open_recording(path) as rec:
        assert rec.format_name == "record3d-r3d" and rec.n_frames == 3 and rec.fps == 60
        i = rec.intrinsics
        # K is column-major on disk: [fx,0,0, 0,fy,0, cx,cy,1].
        assert (i.fx, i.fy, i.cx, i.cy, i.width, i.height) == (60.0, 61.0, 31.5, 23.5, 64, 48)
        frames = list(rec.frames())
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.timestamp for f in frames] == pytest.approx([0, 1 / 60, 2 / 60])
    for f, d in zip(frames, truth["depths"], strict=True):
        assert f.depth.shape == (48, 64) and f.color.shape == (48, 64, 3)
        # Nearest upsampling by 4: every 4x4 block is one depth sample.
        np.testing.assert_array_equal(f.depth[1::4, 1::4], d)
        np.testing.assert_array_equal(f.depth[2::4, 3::4], d)
        assert np.isnan(f.depth[:4, :4]).all() and np.isfinite(f.depth[4:, 4:]).all()
        assert np.abs(f.color[10, 5].astype(int) - (200, 30, 30)).max() < 12  # RGB, not BGR
        assert np.abs(f.color[10, 60].astype(int) - (20, 40, 220)).max() < 12


def test_min_confidence_drops_low_confidence_depth(tmp_path):
    path = tmp_path / "take.r3d"

    def conf(i):  # frame 1 has no map at all
        if i == 1:
            return None
        c = np.full((12, 16), 2, np.uint8)
        c[:, :4] = 0
        c[:, 4:8] = 1
        return c

    truth = write_r3d(path, n=3, conf=conf)
    with open_recording(path) as rec:
        every = list(rec.frames())
    for level, dropped_cols in ((1, 4), (2, 8)):
        with open_recording(path, registration="depth", min_confidence=level) as rec:
            got = list(rec.frames())
            info = dict(rec.source_info)
        for f, d in zip(got, truth["depths"], strict=True):
            if f.index == 1:  # no confidence map: depth kept as recorded
                np.testing.assert_array_equal(f.depth, every[1].depth[::4, ::4])
                continue
            assert np.isnan(f.depth[:, :dropped_cols]).all()
            np.testing.assert_array_equal(f.depth[1:, dropped_cols:], d[1:, dropped_cols:])
        assert info["frames_without_confidence"] == 1 and info["min_confidence"] == level
    from glovelabel.errors import ConfigError

    with pytest.raises(ConfigError, match="--min-confidence must be 0, 1 or 2"):
        open_recording(path, min_confidence=5)


def test_registration_depth_grid(tmp_path):
    path = tmp_path / "take.r3d"
    truth = write_r3d(path, n=2)
    rec = open_recording(path, registration="depth")
    assert (rec.intrinsics.width, rec.intrinsics.height) == (16, 12)
    assert rec.intrinsics.fx == pytest.approx(15.0) and rec.intrinsics.cy == pytest.approx(23.5 / 4)
    f = next(iter(rec.frames()))
    assert f.color.shape == (12, 16, 3)
    np.testing.assert_array_equal(f.depth, truth["depths"][0])


@pytest.mark.parametrize("skip,match", [(("metadata",), "metadata entry is missing"),
                                        (("depth",), "lack rgbd/N.depth")])
def test_truncated_archive_contents(tmp_path, skip, match):
    path = tmp_path / "t.r3d"
    write_r3d(path, n=3, skip=skip)
    with pytest.raises(RecordingError, match=match) as e:
        open_recording(path)
    assert str(path) in str(e.value)


def test_truncated_zip(tmp_path):
    good = tmp_path / "good.r3d"
    write_r3d(good, n=3)
    cut = tmp_path / "cut.r3d"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(RecordingError, match="truncated") as e:
        open_recording(cut)
    assert str(cut) in str(e.value)


def test_corrupt_depth_entry_is_skipped(tmp_path):
    path = tmp_path / "c.r3d"
    write_r3d(path, n=3, bad_depth=(1,))
    rec = open_recording(path)
    assert [f.index for f in rec.frames()] == [0, 2]
    assert rec.n_skipped == 1


def test_zip_without_frames(tmp_path):
    path = tmp_path / "e.r3d"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("metadata", '{"w": 4, "h": 4, "dw": 2, "dh": 2, "K": [1,0,0,0,1,0,2,2,1]}')
    with pytest.raises(RecordingError, match="no rgbd/N.jpg"):
        open_recording(path)


def test_nothing_decodable_is_an_error(tmp_path):
    path = tmp_path / "all_bad.r3d"
    write_r3d(path, n=2, bad_depth=(0, 1))
    with pytest.raises(RecordingError, match="no frame could be decoded"):
        list(open_recording(path).frames())


def test_parallel_decoding_gives_the_frames_of_one_thread_in_order(tmp_path, monkeypatch):
    import threading

    import glovelabel.readers.base as base

    path = tmp_path / "p.r3d"
    write_r3d(path, n=12, bad_depth=(5,))
    with open_recording(path) as rec:
        par = list(rec.frames(start=1, end=11, every=2))
        assert rec.n_skipped == 1  # frame 5
    monkeypatch.setattr(base, "DECODE_THREADS", 0)
    with open_recording(path) as rec:
        one = list(rec.frames(start=1, end=11, every=2))
    assert [f.index for f in par] == [1, 3, 7, 9] == [f.index for f in one]
    for a, b in zip(par, one, strict=True):
        assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth, equal_nan=True)
    monkeypatch.undo()
    with open_recording(path) as rec:
        it = rec.frames()
        next(iter(it))
        it.close()  # a consumer that stops early leaves no decoding threads behind
    assert not any(t.name.startswith("r3d-decode") and t.is_alive() for t in threading.enumerate())
