"""RealSense recordings in ROS bags, written here with rosbags' writers (conftest.py).

The synthetic scene is a box before a wall: the depth camera's image and the colour camera's
image are ray cast independently in conftest.py, so registered depth can be checked against
what the colour camera sees and against a reprojection written out in this file.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from glovelabel.errors import ConfigError, RecordingError
from glovelabel.readers import ReadOptions, open_recording
from glovelabel.readers.registration import CameraModel, distort_rs_modified, undistort_pixels
from glovelabel.readers.rosbag.pairing import PairCounts, pair_by_time

from .conftest import (
    BOX_RGB,
    BOX_Z,
    RS_COLOR_K,
    RS_COLOR_SIZE,
    RS_DEPTH_K,
    RS_R,
    RS_T,
    WALL_Z,
    aligned_depth_m,
    distort_rs,
    ramp_image,
    rs_color,
    rs_depth_m,
    write_librealsense_bag,
    write_realsense_ros_bag,
)


def _reproject(depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every valid depth pixel -> (u, v, z) in the pinhole colour camera, written out by hand."""
    fx, fy, cx, cy = RS_DEPTH_K
    vv, uu = np.nonzero(np.isfinite(depth_m) & (depth_m > 0))
    z = depth_m[vv, uu]
    pts = np.stack([(uu - cx) / fx * z, (vv - cy) / fy * z, z], axis=1)
    pc = pts @ RS_R.T + RS_T
    cfx, cfy, ccx, ccy = RS_COLOR_K
    return cfx * pc[:, 0] / pc[:, 2] + ccx, cfy * pc[:, 1] / pc[:, 2] + ccy, pc[:, 2]


def _check_registered(frames, first_index: int = 0) -> None:
    w, h = RS_COLOR_SIZE
    for f in frames:
        k = f.index
        assert f.color.shape == (h, w, 3) and f.depth.shape == (h, w) and f.depth.dtype == np.float32
        np.testing.assert_array_equal(f.color, rs_color(k))
        u, v, z = _reproject(rs_depth_m(k))
        ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
        inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        got = f.depth[vi[inside], ui[inside]]
        # Each reprojected point lands where the registered image holds it or a nearer surface.
        assert np.isfinite(got).all()
        assert (got <= z[inside] + 1e-4).all()
        assert np.median(np.abs(got - z[inside])) < 1e-3
        # What the colour camera sees as box has the box's depth; as wall, the wall's (edges aside).
        box = (f.color == BOX_RGB).all(-1)
        inner = box & np.roll(box, 2, 0) & np.roll(box, -2, 0) & np.roll(box, 2, 1) & np.roll(box, -2, 1)
        assert inner.sum() > 100
        assert np.nanmax(np.abs(f.depth[inner] - BOX_Z)) < 0.02
        wall = ~box & ~np.roll(box, 3, 1) & ~np.roll(box, -3, 1) & np.isfinite(f.depth)
        assert np.nanmedian(f.depth[wall]) == pytest.approx(WALL_Z, abs=0.03)


def test_librealsense_bag_registered_against_independent_reprojection(tmp_path):
    path = write_librealsense_bag(tmp_path / "take.bag", n=6, unit=0.0001)
    with open_recording(path) as rec:
        assert rec.source_info["layout"] == "librealsense" and rec.source_info["bag"] == "ROS 1"
        assert rec.source_info["depth_unit_m"] == 0.0001  # the recording's Depth Units option
        assert rec.fps == 30.0 and rec.n_frames == 6
        i = rec.intrinsics
        assert (i.width, i.height, i.fx, i.fy, i.cx, i.cy) == (*RS_COLOR_SIZE, *RS_COLOR_K)
        np.testing.assert_allclose(rec.source_info["depth_to_color_R"], RS_R, atol=1e-9)
        np.testing.assert_allclose(rec.source_info["depth_to_color_t_m"], RS_T, atol=1e-9)
        frames = list(rec.frames())
    assert [f.index for f in frames] == list(range(6))
    np.testing.assert_allclose([f.timestamp for f in frames], np.arange(6) / 30, atol=1e-6)
    _check_registered(frames)


def test_distorted_colour_lens_undistorted_or_kept(tmp_path):
    # an Inverse Brown-Conrady colour lens (strong radial distortion): auto gives the ideal
    # pinhole colour camera (colour resampled, depth projected with a pinhole); color-raw keeps
    # the recorded image and projects depth through the lens
    dist = (0.45, -0.2, 0.004, -0.006, 0.1)
    path = write_librealsense_bag(tmp_path / "lens.bag", n=2, color_dist=dist, color_fn=lambda k: ramp_image(dist))
    w, h = RS_COLOR_SIZE
    with open_recording(path) as rec:
        assert rec.source_info["color_lens"] == "rs-modified" and "undistorted" in rec.source_info["registration"]
        f = list(rec.frames())[1]
    # each output pixel holds the colour of its own pinhole ray (the ramp), up to interpolation
    # (where that ray falls inside the recorded image, a pixel from its border)
    want, raw = ramp_image().astype(int), ramp_image(dist).astype(int)
    fx, fy, cx, cy = RS_COLOR_K
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    xd, yd = distort_rs((jj - cx) / fx, (ii - cy) / fy, dist)
    inner = (fx * xd + cx > 1) & (fx * xd + cx < w - 2) & (fy * yd + cy > 1) & (fy * yd + cy < h - 2)
    assert inner.mean() > 0.7
    err, err_raw = np.abs(f.color.astype(int) - want)[inner][:, :2], np.abs(raw - want)[inner][:, :2]
    assert err.max() <= 1 and err_raw.max() >= 8, (err.max(), err_raw.max())
    u, v, z = _reproject(rs_depth_m(1))
    ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    assert np.median(np.abs(f.depth[vi[inside], ui[inside]] - z[inside])) < 1e-3
    with open_recording(path, registration="color-raw") as rec:
        assert "distorted" in rec.source_info["registration"]
        g = list(rec.frames())[1]
    np.testing.assert_array_equal(g.color, ramp_image(dist))
    xd, yd = distort_rs((u - cx) / fx, (v - cy) / fy, dist)
    ud, vd = np.rint(fx * xd + cx).astype(int), np.rint(fy * yd + cy).astype(int)
    inside = (ud >= 0) & (ud < w) & (vd >= 0) & (vd < h)
    got = g.depth[vd[inside], ud[inside]]
    assert np.isfinite(got).mean() > 0.99 and np.nanmedian(np.abs(got - z[inside])) < 1e-3


def test_librealsense_version2_property_and_bgr(tmp_path):
    path = write_librealsense_bag(tmp_path / "v2.bag", n=3, unit=0.001, option_style="property",
                                  color_encoding="bgr8")
    with open_recording(path) as rec:
        assert rec.source_info["depth_unit_m"] == 0.001
        _check_registered(list(rec.frames()))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_realsense_ros2_registered(tmp_path, storage):
    path = write_realsense_ros_bag(tmp_path / "ros2", n=5, storage=storage)
    with open_recording(path) as rec:
        assert rec.source_info["layout"] == "realsense-ros" and rec.source_info["bag"] == "ROS 2"
        assert rec.fps == pytest.approx(30.0, rel=1e-3)
        assert rec.source_info["depth_unit_m"] == 0.001  # 16UC1 is millimetres
        np.testing.assert_allclose(rec.source_info["depth_to_color_R"], RS_R, atol=1e-9)
        _check_registered(list(rec.frames()))
    # the storage file stands for its folder
    db = next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    with open_recording(db) as rec:
        assert rec.n_frames == 5


@pytest.mark.parametrize("variant", ["ros1", "tf_static", "compressed"])
def test_realsense_ros_variants(tmp_path, variant):
    # rosbag record of the ROS 1 wrapper; extrinsics only in /tf_static; image_transport's
    # compressed (PNG) colour and compressedDepth depth instead of the raw topics
    kw = {"ros1": dict(ros2=False), "tf_static": dict(extrinsics="tf"), "compressed": dict(compressed=True)}[variant]
    path = write_realsense_ros_bag(tmp_path / ("take.bag" if variant == "ros1" else "take"), n=4, **kw)
    with open_recording(path) as rec:
        assert rec.source_info["bag"] == ("ROS 1" if variant == "ros1" else "ROS 2")
        np.testing.assert_allclose(rec.source_info["depth_to_color_R"], RS_R, atol=1e-9)
        np.testing.assert_allclose(rec.source_info["depth_to_color_t_m"], RS_T, atol=1e-9)
        if variant == "tf_static":
            assert rec.source_info["extrinsics_source"].startswith("/tf_static")
        if variant == "compressed":
            assert rec.source_info["depth_encoding"] == "16UC1; compressedDepth png"
        _check_registered(list(rec.frames()))


def test_realsense_ros2_aligned_passes_through(tmp_path):
    path = write_realsense_ros_bag(tmp_path / "al", n=4, aligned=True, storage="mcap")
    with open_recording(path) as rec:
        assert "aligned" in rec.source_info["registration"]
        assert rec.source_info["depth_topic"].endswith("aligned_depth_to_color/image_raw")
        frames = list(rec.frames())
        raw = list(rec.frames(options=ReadOptions(depth_metres=False)))
    for f, r in zip(frames, raw, strict=True):
        np.testing.assert_array_equal(f.color, rs_color(f.index))
        want = np.round(aligned_depth_m(f.index) * 1000) / 1000
        np.testing.assert_allclose(f.depth, want, atol=1e-6)
        assert r.depth is None and r.depth_unit_m == 0.001
        np.testing.assert_array_equal(r.depth_raw, np.round(aligned_depth_m(f.index) * 1000).astype(np.uint16))


def test_dropped_frames_and_drift_on_one_stream(tmp_path):
    # depth loses frames 2 and 5 and its clock drifts by 1 ms per frame (9 ms by the end):
    # colour 2 and 5 have no partner and leave gaps; every other pair is the right one
    path = write_librealsense_bag(tmp_path / "drop.bag", n=10, drop_depth=(2, 5), depth_drift=0.001)
    with open_recording(path) as rec:
        frames = list(rec.frames())
        assert [f.index for f in frames] == [0, 1, 3, 4, 6, 7, 8, 9]
        assert rec.source_info["unpaired_color"] == 2 and rec.source_info["unpaired_depth"] == 0
    _check_registered(frames)
    # depth losing its first frame, its clock drifting the other way: colour 0 goes unpaired
    path = write_realsense_ros_bag(tmp_path / "cdrop", n=6, drop_depth=(0,), depth_drift=-0.002)
    with open_recording(path) as rec:
        assert [f.index for f in rec.frames()] == [1, 2, 3, 4, 5]
        assert rec.source_info["unpaired_color"] == 1


def test_pairing_streams_nearest_within_tolerance():
    # colour at 30 fps; depth drifting +4 ms per frame, one depth frame (k=1) lost. Pairing
    # follows time, not order: depth 5 (20 ms after colour 5) is nearest colour 6 (13 ms)
    items = []
    for k in range(8):
        items.append((True, k / 30, f"c{k}"))
        if k != 1:
            items.append((False, k / 30 + 0.004 * k, f"d{k}"))
    counts = PairCounts()
    pairs = list(pair_by_time(items, 0.5 / 30, counts))
    assert [(p.index, p.depth) for p in pairs] == [(0, "d0"), (2, "d2"), (3, "d3"), (4, "d4"), (6, "d5"),
                                                   (7, "d6")]
    assert counts.unpaired_color == 2 and counts.unpaired_depth == 1  # colour 1 and 5; depth 7
    for p in pairs:
        assert abs(p.t - p.t_depth) <= 0.5 / 30


def test_frames_selection_and_seek(tmp_path):
    path = write_librealsense_bag(tmp_path / "long.bag", n=40)
    with open_recording(path) as rec:
        assert [f.index for f in rec.frames(start=31, end=36, every=2)] == [31, 33, 35]
        got = rec.frames_at([3, 35])
        assert [f.index for f in got] == [3, 35]
        np.testing.assert_array_equal(got[1].color, rs_color(35))
        pending = next(iter(rec.frames(start=2, options=ReadOptions(defer_convert=True))))
        assert pending.resolve().index == 2


def test_scale_registers_onto_smaller_grid(tmp_path):
    path = write_librealsense_bag(tmp_path / "s.bag", n=2)
    with open_recording(path, scale=0.5) as rec:
        f = next(iter(rec.frames()))
        assert f.depth.shape == (30, 40) and rec.intrinsics.fx == pytest.approx(RS_COLOR_K[0] / 2)
        assert np.nanmin(f.depth) == pytest.approx(BOX_Z, abs=0.03)


def test_chosen_topics_and_unrecognised_layout(tmp_path):
    path = write_realsense_ros_bag(tmp_path / "odd", n=3, ns="/rig/cam_a", aligned=True)
    with open_recording(path) as rec:  # the namespace does not matter to the layout
        assert rec.source_info["layout"] == "realsense-ros"
    with pytest.raises(RecordingError, match="is not an image topic"):
        open_recording(path, color_topic="/nope")
    with open_recording(path, color_topic="/rig/cam_a/color/image_raw",
                        depth_topic="/rig/cam_a/aligned_depth_to_color/image_raw") as rec:
        assert rec.n_frames == 3
    # a bag whose topics follow neither layout: one line listing its image topics
    odd = write_realsense_ros_bag(tmp_path / "odd2", n=2, ns="/x", aligned=True)
    renamed = tmp_path / "renamed"
    _rename_topics(odd, renamed, {"/x/color/image_raw": "/left/rgb", "/x/aligned_depth_to_color/image_raw": "/left/z"})
    with pytest.raises(RecordingError, match=r"image topics: /left/rgb \(2 msgs\), /left/z \(2 msgs\)\); choose "
                       r"the streams with --color-topic and --depth-topic"):
        open_recording(renamed)
    with open_recording(renamed, color_topic="/left/rgb", depth_topic="/left/z", intrinsics="70,70,40,30") as rec:
        assert rec.source_info["intrinsics_source"] == "argument" and len(list(rec.frames())) == 2
    with pytest.raises(ConfigError, match="ROS bags only"):
        open_recording(tmp_path, color_topic="/a")


def _rename_topics(src, dst, mapping):
    from rosbags.rosbag2 import Reader, Writer

    with Reader(src) as r, Writer(dst, version=9) as w:
        conns = {}
        for c in r.connections:
            conns[c.id] = w.add_connection(mapping.get(c.topic, c.topic), c.msgtype, msgdef=c.msgdef.data,
                                           rihs01=c.digest)
        for c, t, raw in r.messages():
            w.write(conns[c.id], t, raw)


def test_bad_bags_one_clear_line(tmp_path):
    nodepth = write_librealsense_bag(tmp_path / "nodepth.bag", n=2, with_depth=False)
    with pytest.raises(RecordingError, match="no depth image topic .*--depth-topic"):
        open_recording(nodepth)
    good = write_librealsense_bag(tmp_path / "good.bag", n=3)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(RecordingError, match="cut.bag: .*(not indexed|truncated)"):
        open_recording(cut)
    mono = write_librealsense_bag(tmp_path / "mono.bag", n=2, color_encoding="bayer_rggb8")
    with pytest.raises(RecordingError, match="unsupported colour encoding 'bayer_rggb8'"):
        open_recording(mono)
    notf = write_librealsense_bag(tmp_path / "notf.bag", n=2, with_tf=False)
    with pytest.raises(RecordingError, match="no extrinsics"):
        open_recording(notf)
    noext = write_realsense_ros_bag(tmp_path / "noext", n=2, extrinsics="none")
    with pytest.raises(RecordingError, match="extrinsics/depth_to_color"):
        open_recording(noext)
    fake = tmp_path / "fake.bag"
    fake.write_text("not a bag\n")
    with pytest.raises(RecordingError, match="fake.bag: cannot read the bag"):
        open_recording(fake)
    lone = tmp_path / "lone" / "x.mcap"
    lone.parent.mkdir()
    shutil.copy(next(p for p in noext.iterdir() if p.suffix == ".db3"), lone)
    with pytest.raises(RecordingError, match="without its metadata.yaml"):
        open_recording(lone)


def test_rs_modified_lens_round_trip_matches_librealsense_formula():
    # rs2_project_point_to_pixel for Modified / Inverse Brown-Conrady, written out here
    c = np.array([0.12, -0.05, 0.002, -0.001, 0.01])
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.6, 0.6, (50, 2))
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 ** 3
    x, y = x * f, y * f
    want = np.stack([x + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x), y + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)], 1)
    np.testing.assert_allclose(distort_rs_modified(xy, np.r_[c, 0, 0, 0]), want, rtol=1e-12)
    K = np.array([[60.0, 0, 32], [0, 61.0, 24], [0, 0, 1]])
    cam = CameraModel(K, np.r_[c, 0, 0, 0], 64, 48, 4.0, np.eye(3), np.zeros(3), model="rs-modified")
    uv = np.stack([K[0, 0] * want[:, 0] + K[0, 2], K[1, 1] * want[:, 1] + K[1, 2]], 1)
    np.testing.assert_allclose(undistort_pixels(uv, cam), xy, atol=1e-7)


def _cli(*args, cwd=None):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "glovelabel.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)


def test_cli_ingest_and_info_on_a_bag(tmp_path):
    import json

    from glovelabel.colour import ColourModel, HSVRange

    path = write_librealsense_bag(tmp_path / "take.bag", n=6)
    model = tmp_path / "m.colour.json"  # the red box is the left glove; no right glove in view
    ColourModel(HSVRange(170, 5, 100, 255, 100, 255), HSVRange(55, 65, 100, 255, 100, 255)).save(model)
    r = _cli("ingest", path, "--model", model, "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "wrote 1 shard(s) (6 frames" in r.stdout
    r = _cli("info", tmp_path / "take.shards", "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["totals"]["frames"] == 6
    shard = info["shards"][0]
    assert shard["source_file"] == "take.bag" and shard["intrinsics"]["fx"] == RS_COLOR_K[0]
    assert 0.05 < shard["class_fractions"]["left"] < 0.5  # the box is labelled
    # bad input through the CLI: one line, exit 2
    nodepth = write_librealsense_bag(tmp_path / "nodepth.bag", n=2, with_depth=False)
    for args, needle in (((nodepth,), "no depth image topic"),
                         ((path, "--depth-topic", "/nope"), "--depth-topic /nope is not an image topic")):
        r = _cli("ingest", *args, "--model", model, cwd=tmp_path)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], r.stderr


def test_image_messages_to_arrays():
    from types import SimpleNamespace

    import cv2

    from glovelabel.readers.rosbag.images import ImageError, color_rgb, depth_array

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 255, (5, 7, 3), dtype=np.uint8)

    def msg(arr, enc, pad=0, big=False):
        h = arr.shape[0]
        body = arr.astype(arr.dtype.newbyteorder(">") if big else arr.dtype).view(np.uint8).reshape(h, -1)
        rows = np.concatenate([body, np.zeros((h, pad), np.uint8)], axis=1)  # padded rows (step > width)
        return SimpleNamespace(height=h, width=arr.shape[1], encoding=enc, is_bigendian=int(big),
                               step=rows.shape[1], data=rows.reshape(-1))

    out = color_rgb(msg(rgb, "rgb8", pad=3))
    np.testing.assert_array_equal(out, rgb)
    assert out.flags.writeable
    np.testing.assert_array_equal(color_rgb(msg(rgb[..., ::-1].copy(), "bgr8")), rgb)
    np.testing.assert_array_equal(color_rgb(msg(rgb[..., 0].copy(), "mono8")), np.repeat(rgb[..., :1], 3, axis=2))
    rgb6 = rgb[:, :6]
    uyvy = cv2.cvtColor(cv2.cvtColor(rgb6, cv2.COLOR_RGB2YUV), cv2.COLOR_RGB2BGR)  # any bytes will do
    packed = uyvy[..., :2].copy()
    np.testing.assert_array_equal(color_rgb(msg(packed, "yuv422")), cv2.cvtColor(packed, cv2.COLOR_YUV2RGB_UYVY))
    d = rng.integers(0, 5000, (5, 7)).astype(np.uint16)
    np.testing.assert_array_equal(depth_array(msg(d, "16UC1", pad=2, big=True)), d)
    f = np.where(d > 100, d / 1000, 0).astype(np.float32)
    got = depth_array(msg(f, "32FC1"))
    np.testing.assert_array_equal(np.isnan(got), f == 0)
    np.testing.assert_allclose(got[f > 0], f[f > 0])
    with pytest.raises(ImageError, match="unsupported depth encoding 'rgb8'"):
        depth_array(msg(rgb, "rgb8"))
    short = msg(d, "16UC1")
    short.data = short.data[:-3]
    with pytest.raises(ImageError, match="needs 70 bytes"):
        depth_array(short)


def test_hpe_train_demo_on_a_bag(tmp_path):
    """`hpe-train demo take.bag` reads the bag through the same reader: one JSON line per frame,
    in order, each with hands or the reason there are none (a box scene: no hand)."""
    import torch

    from glovelabel.cliutil import run_app
    from hpe_train.cli import app
    from hpe_train.engine import save_checkpoint
    from hpe_train.infer.jsonl import read_jsonl
    from hpe_train.models.registry import create_model

    ck = {}
    for task, name, cfg in (("seg", "handseg-8", {"size": [160, 112], "depth_range_m": [0.15, 1.5]}),
                            ("pose", "crossinfomobilenet-64", {"cube_mm": 175.0})):
        torch.manual_seed(0)
        ck[task] = tmp_path / f"{task}.pt"  # untrained, seeded: the test is about reading the bag
        save_checkpoint(ck[task], model=create_model(name), optimizer=None, epoch=1, config={"model": name, **cfg},
                        metrics={})
    path = write_librealsense_bag(tmp_path / "take.bag", n=4)
    out = tmp_path / "demo"
    rc = run_app(app, ["demo", str(path), "-o", str(out), "--seg-model", str(ck["seg"]), "--pose-model",
                       str(ck["pose"]), "--quiet", "--no-video", "--stills", "0"])
    assert rc == 0
    recs = read_jsonl(out / "joints.jsonl")
    assert [r["frame"] for r in recs] == list(range(4))
    assert all(r["hands"] or r["failure"] for r in recs)
