"""Frame folders: the real Open3D RGB-D samples and synthetic TUM / sub-folder layouts."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from glovelabel.errors import RecordingError
from glovelabel.readers import open_recording

from .conftest import scene

PRIMESENSE = "525,525,319.5,239.5"


def test_redwood_color_depth_folders(real_data):
    rec = open_recording(real_data / "open3d-rgbd" / "redwood", intrinsics=PRIMESENSE)
    assert rec.n_frames == 5 and rec.source_info["layout"].startswith("color+depth")
    assert rec.source_info["depth_scale"] == 1000.0
    frames = list(rec.frames())
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    for f in frames:
        assert f.color.shape == (480, 640, 3) and f.depth.shape == (480, 640)
        valid = np.isfinite(f.depth)
        assert 0.5 < valid.mean() <= 1.0
        assert 0.3 < np.nanmedian(f.depth) < 4.0 and np.nanmax(f.depth) < 10
    # Consecutive frames of a slow camera pass look alike: pairing kept the order.
    d = [np.nanmedian(f.depth) for f in frames]
    assert max(d) - min(d) < 0.3


def test_tum_pair_by_name(real_data):
    rec = open_recording(real_data / "open3d-rgbd" / "tum", intrinsics="517.3,516.5,318.6,255.3", depth_scale=5000)
    assert rec.source_info["layout"] == "pairs by name"
    (f,) = list(rec.frames())
    assert f.depth.shape == (480, 640) == f.color.shape[:2]
    assert 0.5 < np.nanmedian(f.depth) < 5.0  # with scale 1000 it would read 5x too far
    raw = open_recording(real_data / "open3d-rgbd" / "tum", intrinsics="517.3,516.5,318.6,255.3")
    assert np.nanmedian(next(iter(raw.frames())).depth) == pytest.approx(5 * np.nanmedian(f.depth), rel=1e-5)


def test_tum_association(tmp_path):
    import cv2

    root = tmp_path / "tum"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb_t = [10.000, 10.033, 10.066, 10.100]
    depth_t = [10.005, 10.040, 10.150]  # 10.066 and 10.100 have no depth within 20 ms
    lines_r, lines_d = ["# rgb"], ["# depth"]
    for k, t in enumerate(rgb_t):
        c, _ = scene(k)
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), cv2.cvtColor(c, cv2.COLOR_RGB2BGR))
        lines_r.append(f"{t:.6f} rgb/{t:.6f}.png")
    for k, t in enumerate(depth_t):
        _, d = scene(k)
        cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), (d * 5).astype(np.uint16))  # 5000 per metre
        lines_d.append(f"{t:.6f} depth/{t:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(lines_r) + "\n")
    (root / "depth.txt").write_text("\n".join(lines_d) + "\n")
    rec = open_recording(root, intrinsics="60,60,32,24")
    assert rec.source_info["layout"] == "tum" and rec.source_info["depth_scale"] == 5000.0
    frames = list(rec.frames())
    assert len(frames) == 2
    assert [f.timestamp for f in frames] == pytest.approx([0.0, 0.033])
    _, d1 = scene(1)
    np.testing.assert_allclose(frames[1].depth[d1 > 0], d1[d1 > 0] / 1000.0, rtol=1e-6)


def test_subfolders_by_order_and_sidecar(tmp_path):
    import cv2

    root = tmp_path / "take"
    for k in range(3):
        c, d = scene(k)
        (root / "rgb").mkdir(parents=True, exist_ok=True)
        (root / "depth").mkdir(exist_ok=True)
        cv2.imwrite(str(root / "rgb" / f"frame{k}.jpg"), cv2.cvtColor(c, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / f"d{k:03d}.png"), d)
    (root / "intrinsics.json").write_text('{"fx": 60, "fy": 60, "cx": 32, "cy": 24, "width": 64, "height": 48, '
                                          '"depth_scale": 1000}')
    rec = open_recording(root)
    assert rec.source_info["layout"].endswith("(by order)")
    assert rec.source_info["intrinsics_source"].startswith("sidecar")
    frames = list(rec.frames(every=2))
    assert [f.index for f in frames] == [0, 2]
    _, d2 = scene(2)
    np.testing.assert_allclose(frames[1].depth[d2 > 0], d2[d2 > 0] / 1000.0, rtol=1e-6)
    assert np.isnan(frames[1].depth[0, 0])


def test_folder_errors(tmp_path, real_data):
    import cv2

    with pytest.raises(RecordingError, match="no intrinsics") as e:
        open_recording(real_data / "open3d-rgbd" / "redwood")
    assert "redwood" in str(e.value)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RecordingError, match="not a frame folder"):
        open_recording(empty)
    eight = tmp_path / "eight"
    eight.mkdir()
    c, d = scene(0)
    cv2.imwrite(str(eight / "a_color.png"), c)
    cv2.imwrite(str(eight / "a_depth.png"), (d // 8).astype(np.uint8))
    with pytest.raises(RecordingError, match="need 16-bit") as e:
        open_recording(eight, intrinsics="60,60,32,24")
    assert "a_depth.png" in str(e.value)
    copy = tmp_path / "redwood"
    shutil.copytree(real_data / "open3d-rgbd" / "redwood", copy)
    (copy / "depth" / "00004.png").unlink()
    (copy / "depth" / "00009.png").write_bytes((copy / "depth" / "00003.png").read_bytes())
    rec = open_recording(copy, intrinsics=PRIMESENSE)  # 4 stems match, the odd one is ignored
    assert rec.n_frames == 4
