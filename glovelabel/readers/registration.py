"""Depth registered into a separate colour camera: shared by the Azure Kinect and RealSense readers.

Every valid depth pixel is unprojected to a ray with the depth camera's lens model, scaled by
its depth, moved into the colour camera with the recorded extrinsics (X_colour = R X_depth + t,
metres) and projected onto the output grid, keeping the nearest surface where several land
(a z-buffer). The output grid is the colour camera made ideal (pinhole; the colour image is
undistorted to match) or the recorded, distorted colour image (``undistort=False``).

Lens models (``CameraModel.model``), both on the normalised image plane (z = 1):
- ``opencv``: OpenCV's rational + tangential model, coefficients (k1, k2, p1, p2, k3, k4, k5,
  k6). This is Azure Kinect's Brown-Conrady, ROS ``plumb_bob`` / ``rational_polynomial``, and
  librealsense's "Brown Conrady" (its tangential terms use the undistorted point).
- ``rs-modified``: librealsense's "Modified Brown Conrady" and "Inverse Brown Conrady"
  (``rs2_project_point_to_pixel`` uses one forward formula for both): the radial factor
  (1 + k1 r² + k2 r⁴ + k3 r⁶) scales the point first and the tangential terms use the
  scaled point with the unscaled r². Unprojection inverts it by fixed-point iteration, as
  ``rs2_deproject_pixel_to_point`` does.
A camera whose coefficients are all zero is a pinhole, whatever the model says.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.readers.base import color_to_grid

#: Lens models a CameraModel can carry (see the module docstring).
LENS_MODELS = ("opencv", "rs-modified")


@dataclass(frozen=True)
class CameraModel:
    """One camera: pixel K (origin at the centre of the top-left pixel), distortion
    coefficients (k1, k2, p1, p2, k3, k4, k5, k6) of lens ``model``, size in pixels, metric
    radius (normalised image plane; projections beyond it are invalid), and R, t (metres)
    from depth-camera to this camera's frame."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    metric_radius: float
    R: np.ndarray
    t: np.ndarray
    model: str = "opencv"

    def __post_init__(self) -> None:
        if self.model not in LENS_MODELS:
            raise ValueError(f"unknown lens model {self.model!r} (choose from {', '.join(LENS_MODELS)})")

    @property
    def intrinsics(self) -> Intrinsics:
        """The pinhole part (pixels at ``width`` x ``height``), distortion left out."""
        return Intrinsics.from_K(self.K, self.width, self.height)

    @property
    def is_pinhole(self) -> bool:
        """Whether every distortion coefficient is zero."""
        return not np.any(self.dist)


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


def distort_rs_modified(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """librealsense's forward Modified / Inverse Brown-Conrady of Nx2 normalised points:
    radial scaling first, then tangential terms on the scaled point (unscaled r²)."""
    k1, k2, p1, p2, k3 = dist[:5]
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xs, ys = x * f, y * f
    xd = xs + 2 * p1 * xs * ys + p2 * (r2 + 2 * xs * xs)
    yd = ys + 2 * p2 * xs * ys + p1 * (r2 + 2 * ys * ys)
    return np.stack([xd, yd], axis=1)


def distort_points(xy: np.ndarray, cam: CameraModel) -> np.ndarray:
    """Nx2 undistorted normalised points -> distorted normalised points with ``cam``'s model."""
    if cam.model == "rs-modified":
        return distort_rs_modified(xy, cam.dist)
    return distort(xy, cam.dist)


def _undistort_rs_modified(xy_d: np.ndarray, dist: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Invert :func:`distort_rs_modified` by librealsense's fixed-point iteration."""
    k1, k2, p1, p2, k3 = dist[:5]
    x0, y0 = xy_d[:, 0], xy_d[:, 1]
    x, y = x0.copy(), y0.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xq, yq = x * f, y * f
        dx = 2 * p1 * xq * yq + p2 * (r2 + 2 * xq * xq)
        dy = 2 * p2 * xq * yq + p1 * (r2 + 2 * yq * yq)
        x, y = (x0 - dx) / f, (y0 - dy) / f
    return np.stack([x, y], axis=1)


def undistort_pixels(uv: np.ndarray, cam: CameraModel) -> np.ndarray:
    """Nx2 float64 pixels of ``cam`` -> Nx2 rays on the z = 1 plane (not yet checked)."""
    import cv2

    if cam.model == "rs-modified":
        xy_d = np.stack([(uv[:, 0] - cam.K[0, 2]) / cam.K[0, 0], (uv[:, 1] - cam.K[1, 2]) / cam.K[1, 1]], axis=1)
        return _undistort_rs_modified(xy_d, cam.dist)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)
    return cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, None, None, None, crit).reshape(-1, 2)


def depth_rays(depth: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """(float32 (H*W)x2 rays on the z = 1 plane, bool validity) for every depth pixel."""
    jj, ii = np.meshgrid(np.arange(depth.width, dtype=np.float64), np.arange(depth.height, dtype=np.float64))
    uv = np.stack([jj.ravel(), ii.ravel()], axis=-1)
    xy = undistort_pixels(uv, depth)
    # Fixed-point undistortion can stall or find a wrong root near the rim: keep a ray
    # only if it projects back onto its pixel and lies inside the calibrated radius.
    d = distort_points(xy, depth)
    back = np.stack([depth.K[0, 0] * d[:, 0] + depth.K[0, 2], depth.K[1, 1] * d[:, 1] + depth.K[1, 2]], axis=1)
    ok = (np.linalg.norm(back - uv, axis=1) < 0.05) & ((xy ** 2).sum(axis=1) < depth.metric_radius ** 2)
    return xy.astype(np.float32), ok


def undistort_maps(cam: CameraModel, K_out: np.ndarray, size: tuple[int, int]):
    """cv2.remap maps (CV_16SC2 pair) taking ``cam``'s recorded image onto a pinhole ``K_out``
    grid of ``size`` = (width, height)."""
    import cv2

    if cam.model == "opencv":
        return cv2.initUndistortRectifyMap(cam.K, cam.dist, None, K_out, size, cv2.CV_16SC2)
    w, h = size
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xy = np.stack([(jj.ravel() - K_out[0, 2]) / K_out[0, 0], (ii.ravel() - K_out[1, 2]) / K_out[1, 1]], axis=1)
    d = distort_points(xy, cam)
    mx = (cam.K[0, 0] * d[:, 0] + cam.K[0, 2]).reshape(h, w).astype(np.float32)
    my = (cam.K[1, 1] * d[:, 1] + cam.K[1, 2]).reshape(h, w).astype(np.float32)
    return cv2.convertMaps(mx, my, cv2.CV_16SC2)


class DepthRegistration:
    """Reprojects uint16 depth on the depth camera's grid onto a colour-camera grid.

    ``undistort``: True = ideal pinhole colour camera (the colour image is undistorted too;
    nothing to do for a pinhole colour camera); False = the recorded distorted colour image.
    ``out_size`` = (width, height) of the output grid, a scaled copy of the colour camera's.
    ``rays``: precomputed :func:`depth_rays` of the depth camera (they take a while).
    """

    def __init__(self, depth: CameraModel, color: CameraModel, out_size: tuple[int, int], undistort: bool = True,
                 rays: tuple[np.ndarray, np.ndarray] | None = None):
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
        # A pinhole colour camera is its own ideal camera: both output grids are the same.
        self._project_pinhole = undistort or color.is_pinhole
        self.maps = None
        if undistort and not color.is_pinhole:
            self.maps = undistort_maps(color, self.out_intrinsics.K, (self.out_w, self.out_h))

    def to_color(self, pixel_index: np.ndarray, z_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Depth pixels (flat indices on the depth grid) at depth ``z_m`` (metres) ->
        (u, v) in output-grid pixels and z in metres in the colour camera."""
        # X_c = R (z * ray) + t = z * (R ray) + t, with R ray precomputed per depth pixel.
        rr = self.rotated_rays
        xc = rr[0][pixel_index] * z_m + self.t[0]
        yc = rr[1][pixel_index] * z_m + self.t[1]
        zc = rr[2][pixel_index] * z_m + self.t[2]
        if self._project_pinhole:
            K = self.out_intrinsics
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = np.float32(1.0) / zc
                u = np.float32(K.fx) * xc * inv + np.float32(K.cx)
                v = np.float32(K.fy) * yc * inv + np.float32(K.cy)
            return u, v, zc
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.stack([xc / zc, yc / zc], axis=1).astype(np.float64)
        bad = ~((xy ** 2).sum(axis=1) < self.color_cam.metric_radius ** 2)
        d = distort_points(xy, self.color_cam)
        K = self.color_cam.K
        # Resampling a grid by s maps pixel centres as (u + 0.5) * s - 0.5.
        u = ((K[0, 0] * d[:, 0] + K[0, 2]) + 0.5) * self.scale - 0.5
        v = ((K[1, 1] * d[:, 1] + K[1, 2]) + 0.5) * self.scale - 0.5
        u[bad] = np.nan
        return u.astype(np.float32), v.astype(np.float32), zc

    def register(self, raw: np.ndarray, unit_m: float = 0.001) -> np.ndarray:
        """uint16 depth (``unit_m`` metres per step, 0 invalid) on the depth grid -> float32
        metres, NaN holes, on the output grid; where several depth pixels land on one pixel
        the nearest wins."""
        flat = raw.reshape(-1)
        idx = np.flatnonzero((flat > 0) & self.ray_ok)
        z = flat[idx].astype(np.float32) * np.float32(unit_m)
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

        if self.maps is not None:
            return cv2.remap(rgb, self.maps[0], self.maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return color_to_grid(rgb, self.out_w, self.out_h)
