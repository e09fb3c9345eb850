import numpy as np
import pytest

from glovelabel.camera import Intrinsics, depth_from_uint16, depth_to_uint16


def test_scaled_intrinsics_scale_all_four():
    k = Intrinsics(500.0, 510.0, 320.0, 240.0, 640, 480).scaled(0.5)
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (250.0, 255.0, 160.0, 120.0, 320, 240)


def test_project_backproject_roundtrip():
    k = Intrinsics(241.42, 241.42, 160.0, 120.0, 320, 240)
    depth = np.full((240, 320), 0.5, dtype=np.float32)
    pts = k.backproject(depth)
    uv = k.project(pts.reshape(-1, 3)).reshape(240, 320, 2)
    jj, ii = np.meshgrid(np.arange(320), np.arange(240))
    assert np.allclose(uv[..., 0], jj) and np.allclose(uv[..., 1], ii)


def test_uint16_roundtrip_keeps_nan_invalid():
    d = np.array([[0.5, np.nan], [1.2345, 0.0]], dtype=np.float32)
    raw = depth_to_uint16(d)
    assert raw.dtype == np.uint16 and raw[0, 0] == 500 and raw[0, 1] == 0 and raw[1, 1] == 0
    assert raw[1, 0] in (1234, 1235)
    back = depth_from_uint16(raw)
    assert np.isnan(back[0, 1]) and np.isnan(back[1, 1])
    assert abs(back[0, 0] - 0.5) < 1e-6


def test_intrinsics_parse_rejects_garbage():
    import pytest

    from glovelabel.errors import InputError

    with pytest.raises(InputError):
        Intrinsics.parse("1,2,3", 640, 480)


def test_atomic_write_gives_normal_permissions(tmp_path):
    import os

    from glovelabel.atomic import write_text

    p = tmp_path / "x.txt"
    write_text(p, "hi")
    mask = os.umask(0)
    os.umask(mask)
    assert p.read_text() == "hi" and (p.stat().st_mode & 0o777) == (0o666 & ~mask)


@pytest.mark.parametrize("unit", [0.001, 0.0001, 1 / 5000])
def test_depth_from_uint16_equals_the_numpy_reference_bit_for_bit(unit):
    from glovelabel.camera import depth_from_uint16

    rng = np.random.default_rng(7)
    raw = rng.integers(0, 65536, (48, 64)).astype(np.uint16)
    raw[rng.random(raw.shape) < 0.2] = 0
    for r in (raw, raw[::2, 1::3], raw.astype(">u2")):  # contiguous, strided, big-endian
        want = np.asarray(r, np.float32) * np.float32(unit)
        want[r == 0] = np.nan
        got = depth_from_uint16(r, unit)
        assert got.dtype == np.float32 and np.array_equal(got, want, equal_nan=True)


@pytest.mark.parametrize("shape", [(1, 1), (4, 1), (1, 4)])
def test_depth_from_uint16_on_tiny_windows(shape):
    # the labeller converts windows around the gloves, which can be a single pixel or column
    raw = np.arange(np.prod(shape), dtype=np.uint16).reshape(shape) * np.uint16(500)
    d = depth_from_uint16(raw, 0.001)
    assert d.shape == shape and d.dtype == np.float32
    assert np.isnan(d.ravel()[0]) and np.allclose(d.ravel()[1:], raw.ravel()[1:] * 0.001)


def test_i420_box_rgb_equals_the_box_of_the_full_conversion():
    import cv2

    from glovelabel.camera import i420_box_rgb, i420_to_rgb

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (60, 84, 3), dtype=np.uint8)
    i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
    full = i420_to_rgb(i420)
    assert full.shape == (60, 84, 3)
    # heights with h % 4 == 2 put the chroma planes' boundary mid-row; widths down to 2
    for x, y, w, h in [(0, 0, 84, 60), (2, 4, 10, 6), (20, 30, 2, 2), (82, 58, 2, 2), (6, 0, 78, 14), (0, 2, 84, 58)]:
        assert np.array_equal(i420_box_rgb(i420, x, y, w, h), full[y:y + h, x:x + w]), (x, y, w, h)
    for bad in [(1, 0, 4, 4), (0, 0, 3, 4), (80, 0, 6, 4), (0, 0, 0, 2)]:
        with pytest.raises(ValueError, match="even-aligned"):
            i420_box_rgb(i420, *bad)


def test_i420_planes_and_the_one_array_layout_agree():
    import cv2

    from glovelabel.camera import I420Planes, i420_box_rgb, i420_planes, i420_to_rgb

    rng = np.random.default_rng(5)
    i420 = cv2.cvtColor(rng.integers(0, 256, (20, 36, 3), dtype=np.uint8), cv2.COLOR_RGB2YUV_I420)
    y, u, v = i420_planes(i420)
    assert y.shape == (20, 36) and u.shape == v.shape == (10, 18)
    planes = I420Planes(y.copy(), u.copy(), v.copy())
    assert planes.shape == i420.shape and planes.dtype == np.uint8
    assert np.array_equal(planes.contiguous(), i420)
    assert all(np.array_equal(a, b) for a, b in zip(i420_planes(planes), (y, u, v), strict=True))
    assert np.array_equal(i420_to_rgb(planes), i420_to_rgb(i420))
    assert np.array_equal(i420_box_rgb(planes, 4, 2, 10, 14), i420_box_rgb(i420, 4, 2, 10, 14))
