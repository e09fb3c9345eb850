"""Record3D RGBD mp4: hue-encoded depth | RGB halves, intrinsics JSON in a trailing udta."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.readers import open_recording
from glovelabel.synth.formats import write_rgbd_mp4
from glovelabel.readers.rgbd_mp4 import decode_hue_depth, find_intrinsic_matrix

H, W = 48, 64


def _scene(i):
    jj, ii = np.meshgrid(np.arange(W), np.arange(H))
    depth = (0.3 + 0.9 * jj / (W - 1) + 0.01 * i).astype(np.float32)  # 0.3..1.2 m ramp
    depth[:, :6] = np.nan  # an invalid strip
    color = np.zeros((H, W, 3), np.uint8)
    color[: H // 2] = (250, 120, 10)
    color[H // 2:] = (10, 200, 90)
    return depth, color


def test_hue_decoding_is_the_inverse_of_the_encoding():
    import cv2

    d = np.linspace(0.0, 2.9, 200, dtype=np.float32).reshape(1, -1)
    hsv = np.stack([d / 3 * 360, np.ones_like(d), np.ones_like(d)], axis=-1).astype(np.float32)
    rgb = np.rint(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255).astype(np.uint8)
    np.testing.assert_allclose(decode_hue_depth(rgb), d, atol=0.004)  # 8-bit RGB: ~2 mm steps
    assert np.isnan(decode_hue_depth(np.zeros((2, 2, 3), np.uint8))).all()  # black = no depth


def test_round_trip(tmp_path):
    path = tmp_path / "export.mp4"
    scenes = [_scene(i) for i in range(5)]
    K = [200.0, 0, 0, 0, 201.0, 0, 32.0, 24.0, 1]  # column-major
    write_rgbd_mp4(path, [d for d, _ in scenes], [c for _, c in scenes], K)
    assert find_intrinsic_matrix(path) == K
    rec = open_recording(path)
    assert rec.format_name == "record3d-rgbd-mp4"
    i = rec.intrinsics
    assert (i.fx, i.fy, i.cx, i.cy, i.width, i.height) == (200.0, 201.0, 32.0, 24.0, W, H)
    frames = list(rec.frames())
    assert [f.index for f in frames] == list(range(5))
    for f, (d, c) in zip(frames, scenes, strict=True):
        assert f.color.shape == (H, W, 3) and f.depth.shape == (H, W)
        inner = np.s_[2:-2, 8:-2]  # away from the codec's smearing at the NaN strip edge
        np.testing.assert_allclose(f.depth[inner], d[inner], atol=0.02)
        assert np.isnan(f.depth[:, :4]).all()
        assert np.abs(f.color[10, 30].astype(int) - c[10, 30]).max() < 12
        assert np.abs(f.color[40, 30].astype(int) - c[40, 30]).max() < 12


def test_intrinsics_at_native_resolution_are_rescaled(tmp_path):
    path = tmp_path / "big_k.mp4"
    d, c = _scene(0)
    # K for a 4x larger native RGB image (principal point at its centre).
    write_rgbd_mp4(path, [d], [c], [800.0, 0, 0, 0, 800.0, 0, 128.0, 96.0, 1])
    i = open_recording(path).intrinsics
    assert (i.fx, i.cx, i.cy, i.width) == pytest.approx((200.0, 32.0, 24.0, W))


def test_plain_single_stream_video_is_not_rgbd(tmp_path):
    import av

    from glovelabel.errors import RecordingError

    path = tmp_path / "plain.mp4"
    with av.open(str(path), "w") as cont:
        s = cont.add_stream("mpeg4", rate=30)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        fr = av.VideoFrame.from_ndarray(np.zeros((H, W, 3), np.uint8), format="rgb24")
        for p in list(s.encode(fr)) + list(s.encode(None)):
            cont.mux(p)
    with pytest.raises(RecordingError, match="no depth stream"):
        open_recording(path)
