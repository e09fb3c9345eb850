"""Azure Kinect ``k4arecorder`` .mkv: MJPEG/BGRA colour + gray16be depth, registered here.

The depth camera is a separate camera: every depth pixel is unprojected with the depth
camera's Brown-Conrady model, moved into the colour camera with the factory extrinsics and
projected into the colour image, keeping the nearest surface where several land (z-buffer;
``glovelabel/readers/registration.py``, shared with the RealSense reader).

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
from pathlib import Path
from typing import Any

import numpy as np

from glovelabel.errors import ConfigError, RecordingError
from glovelabel.readers.av_util import frame_gray16, frame_rgb, pix_fmt, stream_tags
from glovelabel.readers.base import check_registration
from glovelabel.readers.container import ContainerRecording
from glovelabel.readers.registration import CameraModel, DepthRegistration, depth_rays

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
        self._reg = DepthRegistration(self.depth_cam, self.color_cam, out, undistort=self._undistort, rays=self._rays)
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
