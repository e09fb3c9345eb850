"""Generic colour + gray16 depth containers (the layout `glovelabel synth` writes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from glovelabel.camera import Intrinsics
from glovelabel.errors import RecordingError
from glovelabel.readers import ReadOptions, decode_only, open_recording

from .conftest import H, INTR, W, scene


@pytest.mark.parametrize("name,color_codec", [("a.mkv", "libx264"), ("b.mov", "libx264"), ("c.mp4", "mpeg4")])
def test_round_trip(container_factory, name, color_codec):
    path = container_factory(name, n=6, color_codec=color_codec, depth_unit_m=0.001)
    with open_recording(path) as rec:
        assert rec.intrinsics == INTR
        assert rec.fps == pytest.approx(30.0)
        assert rec.source_info["depth_unit_source"] == "metadata"
        frames = list(rec.frames())
    assert [f.index for f in frames] == list(range(6))
    assert [f.timestamp for f in frames] == pytest.approx([i / 30 for i in range(6)], abs=1e-3)  # mkv: 1 ms ticks
    for f in frames:
        color, depth_mm = scene(f.index)
        assert f.color.dtype == np.uint8 and f.color.shape == (H, W, 3)
        assert f.depth.dtype == np.float32 and f.depth.shape == (H, W)
        # Depth is lossless: exact millimetres, 0 -> NaN.
        valid = depth_mm > 0
        np.testing.assert_allclose(f.depth[valid], depth_mm[valid] / 1000.0, rtol=1e-6)
        assert np.isnan(f.depth[~valid]).all()
        # Colour went through a lossy codec: compare inside flat regions, RGB order.
        assert np.abs(f.color[20, 10 + 2 * f.index + 6].astype(int) - color[20, 10 + 2 * f.index + 6]).max() < 25
        assert np.abs(f.color[45, 60].astype(int) - color[45, 60]).max() < 25


def test_frame_selection_and_decode_only(container_factory):
    path = container_factory(n=10)
    rec = open_recording(path)
    assert [f.index for f in rec.frames(start=2, end=9, every=3)] == [2, 5, 8]
    assert [f.index for f in rec.frames(start=7)] == [7, 8, 9]
    stats = decode_only(rec)
    assert stats.n_frames == 10 and stats.fps > 0


def _count_decodes(monkeypatch) -> list[int]:
    """Patch PyAV so each decoded video packet's stream index is recorded."""
    import av.packet

    decoded: list[int] = []
    real = av.packet.Packet.decode

    def counting(self):
        if self.stream.type == "video" and self.size:
            decoded.append(self.stream.index)
        return real(self)

    monkeypatch.setattr(av.packet.Packet, "decode", counting)
    return decoded


@pytest.mark.parametrize("name", ["png.mov", "ffv1.mkv"])
def test_sparse_selection_skips_depth_decoding_but_gives_the_same_frames(container_factory, name, monkeypatch):
    # PNG depth packets that no selected frame can pair with are not decoded (FFV1: all are),
    # and decoding stops soon after the range's end instead of running to the end of the file
    path = container_factory(name, n=40)
    with open_recording(path) as rec:
        every1 = {f.index: f for f in rec.frames()}
    decoded = _count_decodes(monkeypatch)
    with open_recording(path) as rec:
        sparse = list(rec.frames(start=1, end=20, every=6, options=ReadOptions(prefetch=0)))
        info, depth_index = dict(rec.source_info), rec._depth_index
    assert [f.index for f in sparse] == [1, 7, 13, 19]
    for f in sparse:
        np.testing.assert_array_equal(f.color, every1[f.index].color)
        np.testing.assert_array_equal(f.depth, every1[f.index].depth)
    assert "unpaired_color" not in info and "unpaired_depth" not in info
    n_depth = decoded.count(depth_index)
    if name.startswith("png"):
        assert n_depth <= 4 * 3  # each selected frame and its two neighbours
    else:
        assert n_depth >= 19
    assert len(decoded) - n_depth < 30  # colour packets: stopped near frame 20 of 40


def test_one_stream_has_a_frame_more(tmp_path):
    from glovelabel.synth.formats import write_rgbd_container

    frames = [scene(i) for i in range(4)]
    path = write_rgbd_container(tmp_path / "x.mkv", [c for c, _ in frames], [d for _, d in frames],
                                intrinsics=INTR, extra_depth=[scene(4)[1]])
    rec = open_recording(path)
    got = list(rec.frames())
    assert [f.index for f in got] == [0, 1, 2, 3]
    assert rec.source_info["unpaired_depth"] == 1


def test_depth_unit_from_metadata(container_factory):
    path = container_factory(depth_unit_m=0.0001)
    f = next(iter(open_recording(path).frames()))
    assert np.nanmin(f.depth) == pytest.approx(0.05, abs=1e-6)  # 500 units of 0.1 mm


def test_intrinsics_priority(container_factory, tmp_path):
    path = container_factory("p.mkv", intrinsics=None)
    with pytest.raises(RecordingError, match="no intrinsics") as e:
        open_recording(path)
    assert str(path) in str(e.value)
    rec = open_recording(path, intrinsics="50,51,32,24")
    assert rec.intrinsics == Intrinsics(50, 51, 32, 24, W, H) and rec.source_info["intrinsics_source"] == "argument"
    # A sidecar at twice the resolution beats the argument and is rescaled to the colour size.
    (tmp_path / "p.intrinsics.json").write_text(json.dumps(INTR.scaled(2.0).to_dict()))
    rec = open_recording(path, intrinsics="50,51,32,24")
    assert rec.intrinsics.fx == pytest.approx(INTR.fx) and rec.intrinsics.width == W
    assert rec.source_info["intrinsics_source"].startswith("sidecar")
    # Metadata beats both.
    path2 = container_factory("q.mkv", intrinsics=Intrinsics(70, 70, 30, 20, W, H))
    assert open_recording(path2, intrinsics="50,51,32,24").intrinsics.fx == 70


def test_bad_sidecar_names_the_file(container_factory, tmp_path):
    path = container_factory("s.mkv", intrinsics=None)
    side = tmp_path / "s.intrinsics.json"
    side.write_text("{not json")
    with pytest.raises(RecordingError, match="not a JSON intrinsics file") as e:
        open_recording(path)
    assert str(side) in str(e.value)


def test_all_invalid_depth_is_rejected_before_any_frame(container_factory):
    path = container_factory(depth_fn=lambda d: np.zeros_like(d))
    it = open_recording(path).frames()
    with pytest.raises(RecordingError, match="depth is invalid") as e:
        next(it)
    assert str(path) in str(e.value)


def test_size_mismatch(tmp_path):
    from glovelabel.synth.formats import write_rgbd_container

    frames = [scene(i) for i in range(3)]
    small = [d[::2, ::2] for _, d in frames]
    path = write_rgbd_container(tmp_path / "m.mkv", [c for c, _ in frames], small, intrinsics=INTR)
    with pytest.raises(RecordingError, match="not registered"):
        open_recording(path)
    rec = open_recording(path, registration="color")
    f = next(iter(rec.frames()))
    assert f.depth.shape == (H, W) and f.depth[1, 1] == pytest.approx(small[0][0, 0] / 1000 if small[0][0, 0] else np.nan,
                                                                      nan_ok=True)
    np.testing.assert_allclose(f.depth[20, 30], small[0][10, 15] / 1000, rtol=1e-6)
    rec = open_recording(path, registration="depth")
    f = next(iter(rec.frames()))
    assert f.color.shape == (H // 2, W // 2, 3) and rec.intrinsics.width == W // 2
    assert rec.intrinsics.fx == pytest.approx(INTR.fx / 2)


def test_no_depth_stream(tmp_path):
    import av

    path = tmp_path / "colour_only.mkv"
    with av.open(str(path), "w") as c:
        s = c.add_stream("mpeg4", rate=30)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        for i in range(3):
            fr = av.VideoFrame.from_ndarray(scene(i)[0], format="rgb24")
            fr.pts = i
            for p in s.encode(fr):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    with pytest.raises(RecordingError, match="no depth stream") as e:
        open_recording(path)
    assert str(path) in str(e.value)


def test_corrupt_packet_is_skipped_and_counted(container_factory, tmp_path):
    import av

    path = container_factory("c.mkv", n=8)
    data = bytearray(path.read_bytes())
    with av.open(str(path)) as c:
        packets = [bytes(p) for p in c.demux(c.streams[0]) if p.size]
    k = data.find(packets[4])
    assert k > 0
    data[k:k + len(packets[4])] = b"\xff" * len(packets[4])
    bad = tmp_path / "bad.mkv"
    bad.write_bytes(bytes(data))
    rec = open_recording(bad)
    got = [f.index for f in rec.frames()]
    assert rec.n_skipped == 1
    assert got == [0, 1, 2, 3, 5, 6, 7]  # numbered by time: the lost frame leaves a gap


def test_truncated_container_yields_what_it_can(container_factory, tmp_path):
    path = container_factory("t.mkv", n=8)
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    got = list(open_recording(cut).frames())
    assert 1 <= len(got) < 8
    assert all(np.isfinite(f.depth).any() for f in got)


@pytest.mark.parametrize("name", ["long.mkv", "long.mov"])
def test_seek_to_a_late_start_gives_the_same_frames(container_factory, name):
    path = container_factory(name, n=90, gop=10)
    rec = open_recording(path, prefetch=0)
    ref = {f.index: f for f in rec.frames(start=60)}  # decoded from 0 would be the same set
    assert sorted(ref) == list(range(60, 90))
    assert rec.source_info.get("seeks") == 1
    full = {f.index: f for f in open_recording(path, prefetch=0).frames() if f.index >= 60}
    assert sorted(full) == sorted(ref)
    for i in (60, 61, 75, 89):
        np.testing.assert_array_equal(ref[i].depth, full[i].depth)
        assert ref[i].timestamp == pytest.approx(full[i].timestamp)
        assert np.abs(ref[i].color.astype(int) - full[i].color).max() <= 2
    assert [f.index for f in rec.frames(start=70, end=80, every=4)] == [70, 74, 78]


def _write_b_frames(path, n: int, has_depth=lambda i: True, options=None):
    """H.264 with B-frames (decode order != presentation order) + FFV1 depth, frame i at pts i
    (intrinsics INTR); frame i gets no depth where ``has_depth(i)`` is false."""
    from fractions import Fraction

    import av

    with av.open(str(path), "w") as c:
        c.metadata["intrinsics"] = INTR.to_json()
        cs = c.add_stream("libx264", rate=30)
        cs.width, cs.height, cs.pix_fmt = W, H, "yuv420p"
        cs.options = {"preset": "medium", "bf": "3", **(options or {})}
        ds = c.add_stream("ffv1", rate=30)
        ds.width, ds.height, ds.pix_fmt = W, H, "gray16le"
        for i in range(n):
            color, depth = scene(i)
            frames = [(cs, av.VideoFrame.from_ndarray(color, format="rgb24"))]
            if has_depth(i):
                frames.append((ds, av.VideoFrame.from_ndarray(depth, format="gray16le")))
            for s, fr in frames:
                fr.pts, fr.time_base = i, Fraction(1, 30)
                for p in s.encode(fr):
                    c.mux(p)
        for s in (cs, ds):
            for p in s.encode(None):
                c.mux(p)
    return path


def test_pairing_with_b_frames_late_and_missing_depth(tmp_path):
    """H.264 with B-frames (decode order != presentation order); the depth stream starts one
    frame late and lacks frame 10: every colour frame gets the depth of its own time."""
    path = _write_b_frames(tmp_path / "bf.mkv", 20, lambda i: i >= 1 and i != 10)
    rec = open_recording(path)
    got = list(rec.frames())
    assert [f.index for f in got] == [i for i in range(1, 20) if i != 10]
    for f in got:
        assert np.nanmin(f.depth) == pytest.approx((500 + f.index) / 1000, abs=1e-6)  # the square's depth
        assert f.timestamp == pytest.approx(f.index / 30, abs=1e-3)
    assert rec.source_info["unpaired_color"] == 2


def test_frame_i420_equals_pyav_to_ndarray(container_factory):
    import av

    from glovelabel.readers.av_util import frame_i420

    path = container_factory("i.mov", n=3)
    with av.open(str(path)) as c:
        frames = [f for f in c.decode(video=0) if f.format.name == "yuv420p"]
    assert frames
    for f in frames:
        assert np.array_equal(frame_i420(f), f.to_ndarray())


@pytest.mark.parametrize("w", [640, 646])  # 640: unpadded rows (views); 646: padded (a copy)
def test_frame_i420_planes_are_views_of_the_decoder_buffers(tmp_path, w):
    import av

    from glovelabel.camera import I420Planes
    from glovelabel.synth.formats import write_rgbd_container
    from glovelabel.readers.av_util import frame_i420, frame_i420_planes

    rng = np.random.default_rng(2)
    colors = [rng.integers(0, 256, (48, w, 3), dtype=np.uint8) for _ in range(2)]
    path = write_rgbd_container(tmp_path / "p.mkv", colors, [np.full((48, w), 900, np.uint16)] * 2)
    with av.open(str(path)) as c:
        frames = [f for f in c.decode(video=0)]
    for f in frames:
        got = frame_i420_planes(f)
        want = frame_i420(f)
        if w == 640:
            assert all(p.line_size == p.width for p in f.planes)
            assert isinstance(got, I420Planes)
            assert np.shares_memory(got.y, np.frombuffer(f.planes[0], np.uint8))
            got = got.contiguous()
        assert np.array_equal(got, want)


@pytest.mark.parametrize("name", ["a.mov", "b.mkv"])
def test_deferred_conversion_gives_the_same_frames(container_factory, name):
    from glovelabel.readers import Frame, PendingFrame

    path = container_factory(name, n=24)
    with open_recording(path) as rec:
        want = list(rec.frames(start=1, every=2))
    with open_recording(path) as rec:
        got = list(rec.frames(start=1, every=2, options=ReadOptions(defer_convert=True, prefetch=0)))
        assert not any(isinstance(f, PendingFrame) for f in rec.frames(start=1, every=2))  # nothing stays set
    # the first frames are converted by the all-invalid-depth check; the rest are left to the caller
    assert any(isinstance(f, PendingFrame) for f in got)
    assert [f.index for f in got] == [f.index for f in want]
    # resolved in another order, from another thread, as ingest's pool does
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        done = list(pool.map(lambda f: f.resolve(), got[::-1]))[::-1]
    assert all(isinstance(f, Frame) for f in done)
    for a, b in zip(done, want, strict=True):
        assert (a.index, a.timestamp) == (b.index, b.timestamp)
        assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth, equal_nan=True)
        assert np.array_equal(a.color_i420, b.color_i420)


@pytest.mark.parametrize("name", ["png.mov", "ffv1.mkv"])
def test_frames_at_decodes_only_what_the_wanted_frames_need(container_factory, name, monkeypatch):
    path = container_factory(name, n=40, gop=10)
    with open_recording(path) as rec:
        full = {f.index: f for f in rec.frames()}
        assert rec.keyframe_indices(0, 40) == [0, 10, 20, 30]
        assert rec.keyframe_indices(5, 25) == [10, 20]
        assert rec.keyframe_indices(0, 300) == [0, 10, 20, 30]  # past the end: what there is
    for want, n_colour in (([0, 10, 20, 30], 4), ([5, 25], 12), ([12], 3), ([0, 10, 39], 12)):
        decoded = _count_decodes(monkeypatch)
        with open_recording(path) as rec:
            got = rec.frames_at(want)
            colour_index, depth_index = rec._color_index, rec._depth_index
            info = dict(rec.source_info)
        monkeypatch.undo()
        assert [f.index for f in got] == want
        for f in got:
            np.testing.assert_array_equal(f.color, full[f.index].color)
            np.testing.assert_array_equal(f.depth, full[f.index].depth)
        # a keyframe alone, or the run from the keyframe before a frame to it
        assert decoded.count(colour_index) == n_colour, want
        if name.startswith("png"):  # intra-only depth: exactly the partners of the wanted frames
            assert decoded.count(depth_index) == len(want)
            assert "unpaired_depth" not in info and "unpaired_color" not in info


def test_frames_at_falls_back_where_packets_cannot_be_chosen(container_factory, tmp_path, monkeypatch):
    # B-frames (decode order != presentation order): no keyframe list, every colour packet up
    # to the last wanted frame is decoded, and the frames are still the right ones
    path = _write_b_frames(tmp_path / "bf.mkv", 24, options={"g": "8"})
    with open_recording(path, intrinsics=INTR) as rec:
        full = {f.index: f for f in rec.frames()}
        assert rec.keyframe_indices(0, 24) is None
        got = rec.frames_at([3, 9, 16])
    assert [f.index for f in got] == [3, 9, 16]
    for f in got:
        np.testing.assert_array_equal(f.color, full[f.index].color)
        np.testing.assert_array_equal(f.depth, full[f.index].depth)


def test_frames_at_edge_cases(container_factory):
    path = container_factory("png.mov", n=12, gop=4)
    with open_recording(path) as rec:
        assert rec.frames_at([]) == []
        assert [f.index for f in rec.frames_at([8, 4, 8, 50])] == [4, 8]  # sorted, unique; 50 is not there
        with pytest.raises(Exception, match="must be >= 0"):
            rec.frames_at([-1, 2])
        rec.close()
        with pytest.raises(RecordingError, match="closed"):
            rec.frames_at([1])


def test_frames_with_planes_only(container_factory):
    path = container_factory("png.mov", n=4)
    with open_recording(path) as rec:
        want = list(rec.frames())
    planes_only = ReadOptions(rgb=False, defer_convert=True)
    with open_recording(path) as rec:
        assert rec.gives_i420  # yuv420p colour on the common grid
        got = [f.resolve() for f in rec.frames(options=planes_only)]
    for a, b in zip(got, want, strict=True):
        assert a.color is None and a.color_i420.shape == (H * 3 // 2, W)
        np.testing.assert_array_equal(a.rgb(), b.color)
        np.testing.assert_array_equal(a.depth, b.depth)
    with open_recording(path) as rec:  # --scale composes: the resized frame has its colour
        rec.set_scale(0.5)
        assert not rec.gives_i420  # resized frames carry RGB only
        small = list(rec.frames(options=ReadOptions(rgb=False)))
    assert small[0].color.shape == (H // 2, W // 2, 3)


@pytest.mark.parametrize("name", ["png.mov", "ffv1.mkv"])
def test_busy_consumer_decodes_the_same_frames(container_factory, name):
    # ingest's setting (PNG depth and small H.264 colour decoded on the reading thread) changes
    # where decoding runs, never what comes out, also for a selection and the seek of a start
    path = container_factory(name, n=6)
    with open_recording(path) as rec:
        want = list(rec.frames())
    busy = ReadOptions(busy_consumer=True)
    with open_recording(path) as rec:
        got = list(rec.frames(options=busy))
        part = list(rec.frames(start=2, every=2, options=busy))
    assert [f.index for f in got] == [f.index for f in want] and [f.index for f in part] == [2, 4]
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.color, b.color)
    np.testing.assert_array_equal(part[1].depth, want[4].depth)
