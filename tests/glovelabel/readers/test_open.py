"""open_recording dispatch and the one-line errors for things that are not recordings."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.errors import ConfigError, RecordingError
from glovelabel.readers import open_recording


def _msg(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text  # one line, for the CLI's "error: ..." output
    return text


@pytest.mark.parametrize("name", ["missing.mov", "missing.r3d", "missing_dir"])
def test_missing(tmp_path, name):
    with pytest.raises(RecordingError) as e:
        open_recording(tmp_path / name)
    assert str(tmp_path / name) in _msg(e) and "no such file" in _msg(e)


@pytest.mark.parametrize("name", ["empty.mov", "empty.mkv", "empty.r3d"])
def test_empty_file(tmp_path, name):
    (tmp_path / name).write_bytes(b"")
    with pytest.raises(RecordingError, match="empty file") as e:
        open_recording(tmp_path / name)
    assert str(tmp_path / name) in _msg(e)


@pytest.mark.parametrize("name", ["notes.mov", "notes.mp4", "notes.mkv"])
def test_text_file_renamed(tmp_path, name):
    (tmp_path / name).write_text("these are my notes, not a video\n" * 20)
    with pytest.raises(RecordingError, match="not a readable recording") as e:
        open_recording(tmp_path / name)
    assert str(tmp_path / name) in _msg(e)


def test_text_file_renamed_r3d(tmp_path):
    (tmp_path / "x.r3d").write_text("hello")
    with pytest.raises(RecordingError, match="not a zip") as e:
        open_recording(tmp_path / "x.r3d")
    assert str(tmp_path / "x.r3d") in _msg(e)


def test_unknown_suffix_and_options(tmp_path, container_factory):
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(RecordingError, match="unknown recording type"):
        open_recording(tmp_path / "x.txt")
    path = container_factory()
    with pytest.raises(RecordingError, match="unknown registration"):
        open_recording(path, registration="sideways")
    with pytest.raises(ConfigError, match="not available"):
        open_recording(path, registration="color-raw")
    with pytest.raises(ConfigError, match="scale"):
        open_recording(path, scale=1.5)
    rec = open_recording(path)
    with pytest.raises(ConfigError):
        rec.frames(start=-1)
    rec.close()
    with pytest.raises(RecordingError, match="closed"):
        rec.frames()


def test_scale_option(container_factory):
    rec = open_recording(container_factory(), scale=0.5)
    f = next(iter(rec.frames()))
    assert f.color.shape == (24, 32, 3) and f.depth.shape == (24, 32)
    assert (rec.intrinsics.width, rec.intrinsics.height) == (32, 24)
    assert rec.intrinsics.fx == pytest.approx(30.0)
    assert rec.source_info["scale"] == 0.5


def test_prefetch_thread_propagates_errors_and_stops(container_factory):
    import threading

    from glovelabel.readers.base import Frame

    before = threading.active_count()
    rec = open_recording(container_factory(n=8))
    assert rec.default_prefetch > 0
    # Breaking out early stops the decode thread (and closes the container in it).
    for f in rec.frames():
        assert isinstance(f, Frame)
        break
    assert threading.active_count() == before
    # Same frames with and without the thread.
    on = [(f.index, float(np.nansum(f.depth))) for f in rec.frames()]
    off = [(f.index, float(np.nansum(f.depth))) for f in open_recording(rec.path, prefetch=0).frames()]
    assert on == off and len(on) == 8

    def broken(start, end, every, options):
        yield from list(type(rec)._frames(rec, start, end, every, options))[:6]
        raise RecordingError(rec.path, "boom")

    rec._frames = broken
    got = []
    with pytest.raises(RecordingError, match="boom"):
        for f in rec.frames():
            got.append(f.index)
    assert got == [0, 1, 2, 3, 4, 5]
    assert threading.active_count() == before


def test_read_options_are_per_read_and_validated(container_factory):
    from glovelabel.errors import ConfigError
    from glovelabel.readers import ReadOptions

    with pytest.raises(ConfigError, match="prefetch must be >= 0"):
        ReadOptions(prefetch=-1)
    rec = open_recording(container_factory(n=4), prefetch=0)
    assert rec.default_prefetch == 0
    lean = list(rec.frames(options=ReadOptions(rgb=False, depth_metres=False)))
    assert lean and all(f.color is None and f.depth is None for f in lean)
    plain = list(rec.frames())  # the next read is a plain one again: nothing stayed on the recording
    assert all(f.color is not None and f.depth is not None for f in plain)
    for a, b in zip(lean, plain, strict=True):
        np.testing.assert_array_equal(a.rgb(), b.color)
        np.testing.assert_array_equal(a.depth_m(), b.depth)
