"""Azure Kinect ``k4arecorder`` .mkv: MJPEG/BGRA colour + gray16be depth, registered here.

The depth camera is a separate camera: every depth pixel is unprojected with the depth
camera's Brown-Conrady model, moved into the colour camera with the factory extrinsics and
projected into the colour image, keeping the nearest surface where several land (z-buffer).

Calibration facts (Azure Kinect SDK, ``calibration.json`` attachment):
- ``ModelParameters`` = cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx, cody, p2, p1 (note p2
  before p1), normalised by the full sensor (depth D0 1024x1024, colour PV0 4096x3072) with
  (0, 0) the top-left corner of the top-left pixel. The radial part is rational
  (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶) and the tangential part matches
  OpenCV, so OpenCV's 8-coefficient model (k1, k2, p1, p2, k3, k4, k5, k6) is the same model.
- A recorded mode is the full sensor binned to a resolution and cropped: cx_px = cx *
  binned_w - crop_x - 0.5 (the 0.5 moves the origin to the centre of the top-left pixel,
  OpenCV's convention), fx_px = fx * binned_w; likewise for y.
- ``Rt`` of a camera maps depth-camera coordinates into it: X_cam = R X_depth + t, R
  row-major, t in metres. Projections with normalised radius beyond ``MetricRadius``
  (0 = not calibrated, the SDK then uses 1.7) are invalid.

Output grid (``registration``): ``color`` (= ``auto``) is the colour camera made ideal: the
colour image is undistorted and depth is projected with a pinhole, so ``intrinsics`` are
exact and ``backproject`` gives true 3D. ``color-raw`` keeps the recorded (distorted)
colour image and projects depth with the colour distortion; ``intrinsics`` are then only
the pinhole part. ``scale`` < 1 registers depth straight onto a smaller colour grid.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.errors import ConfigError, RecordingError
from glovelabel.readers.base import check_registration, color_to_grid
from glovelabel.readers.av_util import frame_gray16, frame_rgb, pix_fmt, stream_tags
from glovelabel.readers.container import ContainerRecording

#: depth mode -> (binned sensor resolution, crop offset, output resolution), pixels (SDK table).
DEPTH_MODES: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "NFOV_2X2BINNED": ((512, 512), (96, 90), (320, 288)),
    "NFOV_UNBINNED": ((1024, 1024), (192, 180), (640, 576)),
    "WFOV_2X2BINNED": ((512, 512), (0, 0), (512, 512)),
    "WFOV_UNBINNED": ((1024, 1024), (0, 0), (1024, 1024)),
    "PASSIVE_IR": ((1024, 1024), (0, 0), (1024, 1024)),
}
#: colour resolution -> (binned 4:3 sensor resolution, crop offset, output resolution), pixels.
COLOR_MODES: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "720P": ((1280, 960), (0, 120), (1280, 720)),
    "1080P": ((1920, 1440), (0, 180), (1920, 1080)),
    "1440P": ((2560, 1920), (0, 240), (2560, 1440)),
    "1536P": ((2048, 1536), (0, 0), (2048, 1536)),
    "2160P": ((3840, 2880), (0, 360), (3840, 2160)),
    "3072P": ((4096, 3072), (0, 0), (4096, 3072)),
}
#: Unprojected depth rays per (calibration hash, depth mode): reopening a device's files is cheap.
_RAY_CACHE: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
#: SDK default when a calibration's MetricRadius is 0 (about a 120 degree field of view).
DEFAULT_METRIC_RADIUS = 1.7


@dataclass(frozen=True)
class CameraModel:
    """One camera in a recorded mode: pixel K (origin at the centre of the top-left pixel),
    OpenCV distortion (k1, k2, p1, p2, k3, k4, k5, k6), size in pixels, metric radius
    (normalised image plane), and R, t (metres) from depth-camera to this camera's frame."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    metric_radius: float
    R: np.ndarray
    t: np.ndarray

    @property
    def intrinsics(self) -> Intrinsics:
        """The pinhole part (pixels at ``width`` x ``height``), distortion left out."""
        return Intrinsics.from_K(self.K, self.width, self.height)


def _raw_camera(path: Path, cal: dict, location: str) -> dict:
    try:
        cams = cal["CalibrationInformation"]["Cameras"]
        cam = next(c for c in cams if c.get("Location") == location)
        params = [float(v) for v in cam["Intrinsics"]["ModelParameters"]]
        model = cam["Intrinsics"]["ModelType"]
        rot = np.array(cam["Rt"]["Rotation"], dtype=np.float64).reshape(3, 3)
        trans = np.array(cam["Rt"]["Translation"], dtype=np.float64).reshape(3)
        size = (int(cam["SensorWidth"]), int(cam["SensorHeight"]))
        radius = float(cam.get("MetricRadius", 0.0))
    except (KeyError, TypeError, ValueError, StopIteration):
        raise RecordingError(path, f"calibration.json has no usable camera {location}") from None
    if len(params) < 14:
        raise RecordingError(path, f"calibration.json camera {location}: {len(params)} model parameters, need 14")
    if "BrownConrady" not in model:
        raise RecordingError(path, f"calibration.json camera {location}: unsupported lens model {model}")
    return {"params": params, "R": rot, "t": trans, "sensor": size, "radius": radius}


def mode_camera(raw: dict, binned: tuple[int, int], crop: tuple[int, int], out: tuple[int, int],
                pre: tuple[tuple[int, int], tuple[int, int]] | None = None) -> CameraModel:
    """Convert a raw (sensor-normalised, corner-origin) camera to pixels of a recorded mode.

    ``pre`` = (binned, crop) of an extra first step on the normalised parameters: legacy
    16:9 colour calibrations are first re-expressed on the 4:3 sensor (SDK behaviour).
    """
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, _codx, _cody, p2, p1 = raw["params"][:14]
    if pre is not None:
        (bw, bh), (ox, oy) = pre
        cx, cy, fx, fy = (cx * bw - ox) / 4096, (cy * bh - oy) / 3072, fx * bw / 4096, fy * bh / 3072
    bw, bh = binned
    K = np.array([[fx * bw, 0.0, cx * bw - crop[0] - 0.5],
                  [0.0, fy * bh, cy * bh - crop[1] - 0.5],
                  [0.0, 0.0, 1.0]])
    dist = np.array([k1, k2, p1, p2, k3, k4, k5, k6], dtype=np.float64)
    radius = raw["radius"] if raw["radius"] > 1e-4 else DEFAULT_METRIC_RADIUS
    return CameraModel(K, dist, out[0], out[1], radius, raw["R"], raw["t"])


def kinect_cameras(path: Path, calibration_json: str | bytes, depth_mode: str, color_mode: str
                   ) -> tuple[CameraModel, CameraModel]:
    """(depth, colour) camera models for the recorded modes, e.g. NFOV_UNBINNED, MJPG_720P."""
    try:
        cal = json.loads(calibration_json)
    except (ValueError, UnicodeDecodeError) as e:
        raise RecordingError(path, f"calibration.json is not JSON ({e})") from None
    if depth_mode not in DEPTH_MODES:
        raise RecordingError(path, f"unsupported depth mode K4A_DEPTH_MODE={depth_mode!r}")
    res = color_mode.split("_")[-1]
    if res not in COLOR_MODES:
        raise RecordingError(path, f"unsupported colour mode K4A_COLOR_MODE={color_mode!r}")
    d_raw, c_raw = _raw_camera(path, cal, "CALIBRATION_CameraLocationD0"), _raw_camera(path, cal,
                                                                                      "CALIBRATION_CameraLocationPV0")
    if d_raw["sensor"] != (1024, 1024):
        raise RecordingError(path, f"depth sensor is {d_raw['sensor']}, expected 1024x1024")
    depth = mode_camera(d_raw, *DEPTH_MODES[depth_mode])
    sw, sh = c_raw["sensor"]
    pre = None
    if sw * 9 // 16 == sh:  # legacy 16:9 calibration: re-express on the 4:3 sensor first
        pre = ((4096, 2304), (0, -384))
    elif sw * 3 // 4 != sh:
        raise RecordingError(path, f"colour sensor {sw}x{sh} is neither 4:3 nor 16:9")
    color = mode_camera(c_raw, *COLOR_MODES[res], pre=pre)
    return depth, color


def distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV rational + tangential distortion of Nx2 normalised points (z = 1 plane);
    ``dist`` = (k1, k2, p1, p2, k3, k4, k5, k6). Same model as the K4A Brown-Conrady."""
    k1, k2, p1, p2, k3, k4, k5, k6 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def depth_rays(depth: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """(float32 (H*W)x2 rays on the z = 1 plane, bool validity) for every depth pixel."""
    import cv2

    jj, ii = np.meshgrid(np.arange(depth.width, dtype=np.float64), np.arange(depth.height, dtype=np.float64))
    uv = np.stack([jj.ravel(), ii.ravel()], axis=-1)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), depth.K, depth.dist, None, None, None, crit).reshape(-1, 2)
    # Fixed-point undistortion can stall or find a wrong root near the rim: keep a ray
    # only if it projects back onto its pixel and lies inside the calibrated radius.
    d = distort(xy, depth.dist)
    back = np.stack([depth.K[0, 0] * d[:, 0] + depth.K[0, 2], depth.K[1, 1] * d[:, 1] + depth.K[1, 2]], axis=1)
    ok = (np.linalg.norm(back - uv, axis=1) < 0.05) & ((xy ** 2).sum(axis=1) < depth.metric_radius ** 2)
    return xy.astype(np.float32), ok


class KinectRegistration:
    """Reprojects Kinect depth (uint16 mm on the depth grid) onto a colour-camera grid.

    ``undistort``: True = ideal pinhole colour camera (colour image undistorted too);
    False = the recorded distorted colour image. ``out_size`` = (width, height) of the
    output grid, a scaled copy of the colour mode's grid.
    """

    def __init__(self, depth: CameraModel, color: CameraModel, out_size: tuple[int, int], undistort: bool = True,
                 rays: tuple[np.ndarray, np.ndarray] | None = None):
        import cv2

        self.depth_cam, self.color_cam, self.undistort = depth, color, undistort
        self.out_w, self.out_h = out_size
        self.scale = self.out_w / color.width
        self.out_intrinsics = color.intrinsics.resized(self.out_w, self.out_h)
        self.rays, self.ray_ok = rays if rays is not None else depth_rays(depth)
        self.t = color.t.astype(np.float32)
        ray3 = np.concatenate([self.rays, np.ones((len(self.rays), 1), np.float32)], axis=1)
        self.rotated_rays = [np.ascontiguousarray(c, dtype=np.float32) for c in (ray3 @ color.R.T.astype(np.float32)).T]
        # Splat footprint (pixels per side): one depth pixel covers this many output pixels.
        ratio = self.out_intrinsics.fx / depth.K[0, 0]
        self.footprint = max(1, math.ceil(ratio - 0.05))
        if undistort:
            K_out = self.out_intrinsics.K
            self.map1, self.map2 = cv2.initUndistortRectifyMap(color.K, color.dist, None, K_out,
                                                               (self.out_w, self.out_h), cv2.CV_16SC2)

    def to_color(self, pixel_index: np.ndarray, z_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Depth pixels (flat indices on the depth grid) at depth ``z_m`` (metres) ->
        (u, v) in output-grid pixels and z in metres in the colour camera."""
        # X_c = R (z * ray) + t = z * (R ray) + t, with R ray precomputed per depth pixel.
        rr = self.rotated_rays
        xc = rr[0][pixel_index] * z_m + self.t[0]
        yc = rr[1][pixel_index] * z_m + self.t[1]
        zc = rr[2][pixel_index] * z_m + self.t[2]
        if self.undistort:
            K = self.out_intrinsics
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = np.float32(1.0) / zc
                u = np.float32(K.fx) * xc * inv + np.float32(K.cx)
                v = np.float32(K.fy) * yc * inv + np.float32(K.cy)
            return u, v, zc
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.stack([xc / zc, yc / zc], axis=1).astype(np.float64)
        bad = ~((xy ** 2).sum(axis=1) < self.color_cam.metric_radius ** 2)
        d = distort(xy, self.color_cam.dist)
        K = self.color_cam.K
        # Resampling a grid by s maps pixel centres as (u + 0.5) * s - 0.5.
        u = ((K[0, 0] * d[:, 0] + K[0, 2]) + 0.5) * self.scale - 0.5
        v = ((K[1, 1] * d[:, 1] + K[1, 2]) + 0.5) * self.scale - 0.5
        u[bad] = np.nan
        return u.astype(np.float32), v.astype(np.float32), zc

    def register(self, raw_mm: np.ndarray) -> np.ndarray:
        """uint16 depth (mm, 0 invalid) on the depth grid -> float32 metres, NaN holes, on the
        output grid; where several depth pixels land on one pixel the nearest wins."""
        flat = raw_mm.reshape(-1)
        idx = np.flatnonzero((flat > 0) & self.ray_ok)
        z = flat[idx].astype(np.float32) * np.float32(0.001)
        u, v, zc = self.to_color(idx, z)
        k = self.footprint
        w, h = self.out_w, self.out_h
        # Range check before the integer cast: far-off projections must not wrap around.
        ok = (zc > 0) & (u > -k) & (u < w + k) & (v > -k) & (v < h + k)
        u, v, zc = u[ok], v[ok], zc[ok]
        # The k x k pixels whose centres lie within k/2 of the point on each axis: even k
        # starts at floor(u) - (k/2 - 1), odd k is centred on the nearest pixel.
        if k % 2 == 0:
            base_u = np.floor(u).astype(np.int32) - (k // 2 - 1)
            base_v = np.floor(v).astype(np.int32) - (k // 2 - 1)
        else:
            base_u = np.rint(u).astype(np.int32) - k // 2
            base_v = np.rint(v).astype(np.int32) - k // 2
        # Output pixel (x, y) takes the nearest point whose footprint covers it, i.e. whose base
        # pixel lies in [x-k+1, x] x [y-k+1, y]: one z-buffer of base pixels (kept from -(k-1) on,
        # at an offset of k-1), then a k x k minimum filter (cv2.erode) over it. The same minima
        # as splatting every point k*k times, for one scatter instead of k*k.
        m = k - 1
        W, H = w + m, h + m
        bu, bv = base_u + m, base_v + m
        inside = (bu >= 0) & (bu < W) & (bv >= 0) & (bv < H)
        base = np.full(W * H, np.inf, dtype=np.float32)
        np.minimum.at(base, bv[inside] * W + bu[inside], zc[inside])
        base = base.reshape(H, W)
        if k > 1:
            import cv2

            base = cv2.erode(base, np.ones((k, k), np.uint8), anchor=(0, 0))
        buf = np.ascontiguousarray(base[:h, :w])
        buf[np.isinf(buf)] = np.nan
        return buf

    def color(self, rgb: np.ndarray) -> np.ndarray:
        """The recorded colour image on the output grid (undistorted if ``undistort``)."""
        import cv2

        if self.undistort:
            return cv2.remap(rgb, self.map1, self.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return color_to_grid(rgb, self.out_w, self.out_h)


class KinectRecording(ContainerRecording):
    """An Azure Kinect recording; frames are registered to the colour camera (see module doc)."""

    format_name = "azure-kinect"

    def __init__(self, path: Path, container, *, registration: str = "auto", intrinsics_file: Path | None = None,
                 **_ignored: Any):
        super().__init__(path)
        check_registration(path, registration, ("auto", "color", "color-raw"))
        by_title = {stream_tags(s).get("title", "").upper(): s for s in container.streams if s.type == "video"}
        if "DEPTH" not in by_title:
            raise RecordingError(path, "Azure Kinect recording without a DEPTH track (recorded with depth off?)")
        if "COLOR" not in by_title:
            raise RecordingError(path, "Azure Kinect recording without a COLOR track (recorded with colour off?)")
        cs, ds = by_title["COLOR"], by_title["DEPTH"]
        self._color_index, self._depth_index = cs.index, ds.index
        depth_mode = stream_tags(ds).get("k4a_depth_mode", "")
        color_mode = stream_tags(cs).get("k4a_color_mode", "")
        cal_text = self._calibration(path, container, intrinsics_file)
        self._cal_key = hashlib.sha1(cal_text).hexdigest()
        self.depth_cam, self.color_cam = kinect_cameras(path, cal_text, depth_mode, color_mode)
        for s, cam, name in ((ds, self.depth_cam, "DEPTH"), (cs, self.color_cam, "COLOR")):
            size = (s.codec_context.width, s.codec_context.height)
            if size != (cam.width, cam.height):
                raise RecordingError(path, f"{name} track is {size[0]}x{size[1]} but its mode implies "
                                     f"{cam.width}x{cam.height}")
        if pix_fmt(ds) not in ("gray16be", "gray16le"):
            raise RecordingError(path, f"DEPTH track is {pix_fmt(ds)}, expected gray16be")
        self._undistort = registration != "color-raw"
        self._rays: tuple[np.ndarray, np.ndarray] | None = None  # per depth camera, reused across scales
        rate = cs.average_rate or cs.guessed_rate
        self.fps = float(rate) if rate else None
        self.n_frames = int(cs.frames) or None
        self.source_info.update({
            "container": container.format.name,
            "color_stream": {"index": cs.index, "codec": cs.codec_context.name, "pix_fmt": pix_fmt(cs),
                             "mode": color_mode},
            "depth_stream": {"index": ds.index, "codec": ds.codec_context.name, "pix_fmt": pix_fmt(ds),
                             "mode": depth_mode},
            "depth_unit_m": 0.001,
            "color_K": self.color_cam.K.tolist(), "color_dist_opencv": self.color_cam.dist.tolist(),
            "depth_K": self.depth_cam.K.tolist(), "depth_dist_opencv": self.depth_cam.dist.tolist(),
            "depth_to_color_R": self.color_cam.R.tolist(), "depth_to_color_t_m": self.color_cam.t.tolist(),
            "intrinsics_source": "recording (calibration.json, mode-specific)",
        })
        self._build(1.0)

    @staticmethod
    def _calibration(path: Path, container, intrinsics_file: Path | None) -> bytes:
        for a in container.streams.attachments:
            tags = stream_tags(a)
            if "k4a_calibration_file" in tags or tags.get("filename", "") == "calibration.json":
                return bytes(a.data)
        if intrinsics_file is not None:
            try:
                return Path(intrinsics_file).read_bytes()
            except OSError as e:
                raise RecordingError(intrinsics_file, f"cannot read calibration ({e.strerror})") from None
        raise RecordingError(path, "Azure Kinect recording without the calibration.json attachment; pass the "
                             "device's calibration.json as --intrinsics-file")

    def _build(self, scale: float) -> None:
        out = (round(self.color_cam.width * scale), round(self.color_cam.height * scale))
        if self._rays is None:
            key = (self._cal_key, self.source_info["depth_stream"]["mode"])
            if key not in _RAY_CACHE:
                if len(_RAY_CACHE) >= 4:
                    _RAY_CACHE.pop(next(iter(_RAY_CACHE)))
                _RAY_CACHE[key] = depth_rays(self.depth_cam)
            self._rays = _RAY_CACHE[key]
        self._reg = KinectRegistration(self.depth_cam, self.color_cam, out, undistort=self._undistort, rays=self._rays)
        self.intrinsics = self._reg.out_intrinsics
        self.source_info["registration"] = (
            f"depth reprojected into the {'undistorted' if self._undistort else 'recorded (distorted)'} colour "
            f"camera at {out[0]}x{out[1]}, z-buffer, {self._reg.footprint}x{self._reg.footprint} px splat")

    def set_scale(self, scale: float) -> None:
        """Register onto a colour grid ``scale`` times the colour mode's (0 < scale <= 1)."""
        if not 0 < scale <= 1:
            raise ConfigError(f"{self.path}: scale must be in (0, 1], got {scale}")
        if scale != 1:
            self._build(scale)
            self.source_info["scale"] = scale

    def _convert(self, color_frame, depth_frame) -> tuple[np.ndarray, np.ndarray]:
        color = self._reg.color(frame_rgb(color_frame))
        depth = self._reg.register(frame_gray16(depth_frame))
        return color, depth
