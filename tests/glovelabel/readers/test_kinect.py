"""Azure Kinect: the real k4arecorder file, checked against independent computations."""

from __future__ import annotations

import json

import numpy as np
import pytest

from glovelabel.readers import open_recording


@pytest.fixture(scope="module")
def kinect_path(real_data):
    return real_data / "azure-kinect-pyk4a" / "recording.mkv"


@pytest.fixture(scope="module")
def calibration(real_data):
    cal = json.loads((real_data / "azure-kinect-pyk4a" / "calibration.json").read_text())
    cams = {c["Location"]: c for c in cal["CalibrationInformation"]["Cameras"]}
    return cams["CALIBRATION_CameraLocationD0"], cams["CALIBRATION_CameraLocationPV0"]


@pytest.fixture(scope="module")
def rec(kinect_path):
    return open_recording(kinect_path)


@pytest.fixture(scope="module")
def frame(rec):
    frames = list(rec.frames())
    assert len(frames) == 1  # the pyk4a test asset holds one capture
    return frames[0]


def _pixels(params, binned_w, binned_h, crop_x, crop_y):
    """Hand conversion of normalised corner-origin parameters to a recorded mode (pixels,
    centre-of-pixel origin): cx*W - crop - 1/2, f*W."""
    cx, cy, fx, fy = params[:4]
    return fx * binned_w, fy * binned_h, cx * binned_w - crop_x - 0.5, cy * binned_h - crop_y - 0.5


def test_intrinsics_in_recorded_modes(rec, calibration):
    d, c = calibration
    # NFOV_UNBINNED: 1024x1024 sensor cropped at (192, 180) to 640x576.
    fx, fy, cx, cy = _pixels(d["Intrinsics"]["ModelParameters"], 1024, 1024, 192, 180)
    np.testing.assert_allclose(rec.depth_cam.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], rtol=1e-9)
    # MJPG_720P: the 4096x3072 sensor binned to 1280x960, cropped 120 rows from the top.
    fx, fy, cx, cy = _pixels(c["Intrinsics"]["ModelParameters"], 1280, 960, 0, 120)
    i = rec.intrinsics
    assert (i.width, i.height) == (1280, 720)
    np.testing.assert_allclose([i.fx, i.fy, i.cx, i.cy], [fx, fy, cx, cy], rtol=1e-9)
    assert i.fx == pytest.approx(611.8, abs=0.1) and i.cy == pytest.approx(365.85, abs=0.01)
    p = c["Intrinsics"]["ModelParameters"]
    # OpenCV order k1, k2, p1, p2, k3..k6; the JSON stores ..., p2, p1 last.
    np.testing.assert_allclose(rec.color_cam.dist, [p[4], p[5], p[13], p[12], p[6], p[7], p[8], p[9]])


def test_registered_depth_is_plausible(frame):
    assert frame.color.shape == (720, 1280, 3) and frame.depth.shape == (720, 1280)
    assert frame.color.dtype == np.uint8 and frame.depth.dtype == np.float32
    valid = np.isfinite(frame.depth)
    assert 0.4 < valid.mean() < 0.8  # NFOV covers the middle of the wider colour view
    assert np.nanmin(frame.depth) > 0.15 and np.nanmax(frame.depth) < 4.0
    assert 1.0 < np.nanmedian(frame.depth) < 2.0
    # Holes inside the covered area are rare: the splat footprint matches pixel spacing.
    inner = valid[200:500, 700:1000]
    assert inner.mean() > 0.97


def _k4a_distort(xy, p):
    """K4A Brown-Conrady (rational radial + tangential), straight from the SDK's formula."""
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx, cody, p2, p1 = p
    x, y = xy[:, 0], xy[:, 1]
    rs = x * x + y * y
    d = (1 + k1 * rs + k2 * rs**2 + k3 * rs**3) / (1 + k4 * rs + k5 * rs**2 + k6 * rs**3)
    xd = x * d + (rs + 2 * x * x) * p2 + 2 * x * y * p1
    yd = y * d + (rs + 2 * y * y) * p1 + 2 * x * y * p2
    return np.stack([xd, yd], axis=1)


def _k4a_unproject(uv, p, fx, fy, cx, cy):
    """Pixel -> z=1 ray by Newton iteration with a numerical Jacobian (no OpenCV)."""
    target = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy], axis=1)
    xy = target.copy()
    for _ in range(30):
        f0 = _k4a_distort(xy, p) - target
        eps = 1e-7
        jx = (_k4a_distort(xy + [eps, 0], p) - _k4a_distort(xy, p)) / eps
        jy = (_k4a_distort(xy + [0, eps], p) - _k4a_distort(xy, p)) / eps
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        dx = (jy[:, 1] * f0[:, 0] - jy[:, 0] * f0[:, 1]) / det
        dy = (-jx[:, 1] * f0[:, 0] + jx[:, 0] * f0[:, 1]) / det
        xy -= np.stack([dx, dy], axis=1)
    return xy


def test_reprojection_matches_independent_numpy(rec, frame, calibration, kinect_path):
    import av

    d, c = calibration
    with av.open(str(kinect_path)) as cont:
        raw = next(cont.decode(video=1)).to_ndarray().astype(np.float64)  # the DEPTH track
    rng = np.random.default_rng(0)
    vv, uu = np.nonzero(raw[100:480, 100:540] > 0)
    pick = rng.choice(len(vv), 40, replace=False)
    uv = np.stack([uu[pick] + 100, vv[pick] + 100], axis=1).astype(np.float64)
    z = raw[uv[:, 1].astype(int), uv[:, 0].astype(int)] / 1000.0
    pd = d["Intrinsics"]["ModelParameters"]
    xy = _k4a_unproject(uv, pd, *_pixels(pd, 1024, 1024, 192, 180))
    pts = np.concatenate([xy * z[:, None], z[:, None]], axis=1)
    R = np.array(c["Rt"]["Rotation"]).reshape(3, 3)
    t = np.array(c["Rt"]["Translation"])
    pc = pts @ R.T + t
    fx, fy, cx, cy = _pixels(c["Intrinsics"]["ModelParameters"], 1280, 960, 0, 120)
    exp_u, exp_v = fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy

    idx = (uv[:, 1] * 640 + uv[:, 0]).astype(int)
    u, v, zc = rec._reg.to_color(idx, z.astype(np.float32))
    np.testing.assert_allclose(u, exp_u, atol=0.02)
    np.testing.assert_allclose(v, exp_v, atol=0.02)
    np.testing.assert_allclose(zc, pc[:, 2], atol=1e-5)
    # The registered image holds that depth at that pixel, or a nearer surface (z-buffer).
    got = frame.depth[np.rint(exp_v).astype(int), np.rint(exp_u).astype(int)]
    assert np.isfinite(got).all()
    assert (got <= pc[:, 2] + 1e-4).all()
    assert np.median(np.abs(got - pc[:, 2])) < 0.01


def _chamfer(depth, dist):
    """Mean distance (px, capped) from foreground depth edges (jumps > 10 cm, nearer side) to
    the nearest colour edge."""
    e = np.zeros(depth.shape, bool)
    for axis in (0, 1):
        a = depth.take(range(depth.shape[axis] - 1), axis=axis)
        b = depth.take(range(1, depth.shape[axis]), axis=axis)
        jump = np.abs(a - b) > 0.1
        sl_a = [slice(None)] * 2
        sl_b = [slice(None)] * 2
        sl_a[axis], sl_b[axis] = slice(0, -1), slice(1, None)
        e[tuple(sl_a)] |= jump & (a < b)
        e[tuple(sl_b)] |= jump & (b < a)
    return float(np.minimum(dist[e], 15).mean())


def test_depth_edges_land_on_colour_edges(frame, kinect_path):
    import cv2

    gray = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY)
    edges = cv2.Canny(gray, 50, 150) > 0
    dist = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 3)
    ours = _chamfer(frame.depth, dist)
    shifted = [_chamfer(np.roll(frame.depth, s, axis=a), dist) for a in (0, 1) for s in (-10, 10)]
    assert all(ours < s for s in shifted), (ours, shifted)
    assert ours < 0.75 * np.mean(shifted)
    # Skipping the reprojection (depth merely resized onto the colour grid) is far worse.
    with av_depth(kinect_path) as raw:
        naive = cv2.resize(np.where(raw > 0, raw / 1000.0, np.nan).astype(np.float32), (1280, 720),
                           interpolation=cv2.INTER_NEAREST)
    assert ours < 0.6 * _chamfer(naive, dist)


class av_depth:
    def __init__(self, path):
        self.path = path

    def __enter__(self):
        import av

        self.c = av.open(str(self.path))
        return next(self.c.decode(video=1)).to_ndarray().astype(np.float64)

    def __exit__(self, *exc):
        self.c.close()


def test_raw_colour_and_half_grid(kinect_path, rec, frame):
    raw = open_recording(kinect_path, registration="color-raw")
    f = next(iter(raw.frames()))
    assert f.depth.shape == (720, 1280) and "distorted" in raw.source_info["registration"]
    # Distortion moves points by a few pixels at most here: same coverage, nearby values.
    assert abs(np.isfinite(f.depth).mean() - np.isfinite(frame.depth).mean()) < 0.05
    half = open_recording(kinect_path, scale=0.5)
    g = next(iter(half.frames()))
    assert g.color.shape == (360, 640, 3) and g.depth.shape == (360, 640)
    assert half.intrinsics.fx == pytest.approx(rec.intrinsics.fx / 2)
    assert np.isfinite(g.depth[100:250, 350:500]).mean() > 0.97  # 1x1 splat is dense at this scale
    assert abs(np.nanmedian(g.depth) - np.nanmedian(frame.depth)) < 0.05


def _rewrite_without_attachment(src, dst, depth_mode="NFOV_UNBINNED"):
    """The real capture re-muxed as a k4a-like file without calibration.json (MJPEG + FFV1)."""
    from fractions import Fraction

    import av

    with av.open(str(src)) as c:
        rgb = next(c.decode(video=0)).to_ndarray(format="rgb24")
    with av.open(str(src)) as c:
        dep = next(c.decode(video=1)).to_ndarray()
    with av.open(str(dst), "w") as out:
        cs = out.add_stream("mjpeg", rate=30)
        cs.width, cs.height, cs.pix_fmt = 1280, 720, "yuvj422p"
        cs.metadata["title"], cs.metadata["K4A_COLOR_MODE"] = "COLOR", "MJPG_720P"
        ds = out.add_stream("ffv1", rate=30)
        ds.width, ds.height, ds.pix_fmt = 640, 576, "gray16le"
        ds.metadata["title"], ds.metadata["K4A_DEPTH_MODE"] = "DEPTH", depth_mode
        for s, fr in ((cs, av.VideoFrame.from_ndarray(rgb, format="rgb24")),
                      (ds, av.VideoFrame.from_ndarray(dep, format="gray16le"))):
            fr.pts, fr.time_base = 0, Fraction(1, 30)
            for p in list(s.encode(fr)) + list(s.encode(None)):
                out.mux(p)
    return dst


def test_missing_calibration_attachment(tmp_path, kinect_path, real_data, frame):
    from glovelabel.errors import RecordingError

    path = _rewrite_without_attachment(kinect_path, tmp_path / "nocal.mkv")
    with pytest.raises(RecordingError, match="without the calibration.json attachment") as e:
        open_recording(path)
    assert str(path) in str(e.value)
    cal = real_data / "azure-kinect-pyk4a" / "calibration.json"
    f = next(iter(open_recording(path, intrinsics_file=cal).frames()))
    # Same depth samples, same calibration: the same registered image.
    np.testing.assert_array_equal(np.isfinite(f.depth), np.isfinite(frame.depth))
    np.testing.assert_allclose(f.depth, frame.depth, equal_nan=True)
    bad = _rewrite_without_attachment(kinect_path, tmp_path / "mode.mkv", depth_mode="NFOV_4X4BINNED")
    with pytest.raises(RecordingError, match="unsupported depth mode"):
        open_recording(bad, intrinsics_file=cal)


def _splat_reference(reg, raw_mm):
    """The z-buffer written out: every point splatted onto its k x k footprint, nearest wins."""
    flat = raw_mm.reshape(-1)
    idx = np.flatnonzero((flat > 0) & reg.ray_ok)
    u, v, zc = reg.to_color(idx, flat[idx].astype(np.float32) * np.float32(0.001))
    k, w, h = reg.footprint, reg.out_w, reg.out_h
    ok = (zc > 0) & (u > -k) & (u < w + k) & (v > -k) & (v < h + k)
    u, v, zc = u[ok], v[ok], zc[ok]
    if k % 2 == 0:
        bu, bv = np.floor(u).astype(np.int32) - (k // 2 - 1), np.floor(v).astype(np.int32) - (k // 2 - 1)
    else:
        bu, bv = np.rint(u).astype(np.int32) - k // 2, np.rint(v).astype(np.int32) - k // 2
    buf = np.full(w * h, np.inf, np.float32)
    for dv in range(k):
        for du in range(k):
            uu, vv = bu + du, bv + dv
            inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
            np.minimum.at(buf, vv[inside] * w + uu[inside], zc[inside])
    buf[np.isinf(buf)] = np.nan
    return buf.reshape(h, w)


@pytest.mark.parametrize("footprint", [1, 2, 3, 4])
def test_zbuffer_by_min_filter_equals_splatting_every_point(rec, kinect_path, footprint):
    import av

    with av.open(str(kinect_path)) as c:
        raw = next(c.decode(video=1)).to_ndarray()
    reg = rec._reg
    saved = reg.footprint
    try:
        reg.footprint = footprint
        got, want = reg.register(raw), _splat_reference(reg, raw)
    finally:
        reg.footprint = saved
    assert np.isfinite(want).sum() > 100_000
    np.testing.assert_array_equal(got, want)


def test_frames_at_on_intra_only_colour(kinect_path, frame):
    # MJPEG colour: every frame is a keyframe, so there is no keyframe list to prefer, and
    # frames_at decodes the wanted frame's own packets only
    with open_recording(kinect_path) as r:
        assert r.keyframe_indices(0, 100) is None
        got = r.frames_at([frame.index])
    assert [f.index for f in got] == [frame.index]
    np.testing.assert_array_equal(got[0].color, frame.color)
    np.testing.assert_array_equal(got[0].depth, frame.depth)
