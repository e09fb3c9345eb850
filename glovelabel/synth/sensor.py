"""Structured-light RGBD sensor effects applied to clean synthetic renders.

The model follows the thesis's description of SL sensors (§3, §3.1): depth noise is mostly
disparity quantisation, so the depth step grows with z^2; the projector/camera baseline
casts "shadows" (no depth) beside foreground edges; pixels at depth discontinuities drop
out; nothing outside the sensor's range is reported. The colour camera is a separate
sensor: slightly misregistered against depth, noisy, auto-exposed and lossily compressed.

All depth arrays are float32 metres with NaN = invalid, HxW; colour is HxWx3 uint8 RGB.
Every function takes a ``numpy.random.Generator`` so results are reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M


@dataclass(frozen=True)
class SensorModel:
    """Parameters of the simulated sensor.

    ``focal_baseline_px_m`` is f * b (pixels * metres) at the image's own resolution: disparity
    in pixels is ``focal_baseline_px_m / z``. Quantisation step and noise are in disparity pixels.
    """

    focal_baseline_px_m: float = 26.0   # f ~ 525 px (640 wide) x b ~ 5 cm
    disparity_step_px: float = 1.0 / 16.0
    disparity_noise_px: float = 0.03
    noise_block_px: int = 4              # SL depth comes from patch matching: errors are blocky
    min_range_m: float = DEPTH_MIN_M
    max_range_m: float = DEPTH_MAX_M
    shadow: bool = True
    max_shadow_px: int = 24
    edge_jump_m: float = 0.02
    edge_dropout_p: float = 0.5
    speckle_holes: int = 0               # random small invalid blobs per frame
    speckle_radius_px: float = 3.0
    # Time-of-flight style "flying pixels": a pixel whose 3x3 neighbourhood spans a depth jump
    # reports, with this probability, a depth between the near and the far surface (the two
    # returns mixed). 0 (the default) leaves the structured-light model as it was.
    flying_pixel_p: float = 0.0
    misregistration_px: tuple[float, float] = (1.0, 0.0)   # colour shift (dx right, dy down)
    color_noise_sigma: float = 2.0       # gaussian, in 0-255 units
    jpeg_quality: int = 90               # 0 disables the in-memory JPEG round trip


def depth_sigma_m(z_m: np.ndarray | float, model: SensorModel) -> np.ndarray:
    """Standard deviation (metres) of the depth noise at depth ``z_m`` (metres): c * z^2.

    Includes the uniform quantisation error (step / sqrt(12)) and the disparity noise.
    """
    z = np.asarray(z_m, dtype=np.float64)
    sd_disp = np.hypot(model.disparity_noise_px, model.disparity_step_px / np.sqrt(12.0))
    return sd_disp * z * z / model.focal_baseline_px_m


def quantise_depth(depth: np.ndarray, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Add disparity noise and quantise disparity: depth steps grow as z^2 (SL sensors)."""
    d = np.asarray(depth, dtype=np.float32)
    fb = np.float32(model.focal_baseline_px_m)
    valid = np.isfinite(d) & (d > 0)
    disp = np.zeros_like(d)
    disp[valid] = fb / d[valid]
    if model.disparity_noise_px > 0:
        # One noise value per b x b block (patch-matching correlation), nearest-upsampled.
        b = max(1, int(model.noise_block_px))
        h, w = d.shape
        coarse = rng.normal(0.0, model.disparity_noise_px, (-(-h // b), -(-w // b))).astype(np.float32)
        noise = np.repeat(np.repeat(coarse, b, axis=0), b, axis=1)[:h, :w]
        disp[valid] += noise[valid]
    if model.disparity_step_px > 0:
        step = np.float32(model.disparity_step_px)
        disp = np.round(disp / step) * step
    out = np.full_like(d, np.nan)
    ok = valid & (disp > 0)
    out[ok] = fb / disp[ok]
    return out


def projector_shadow(depth: np.ndarray, model: SensorModel) -> np.ndarray:
    """Mask (bool HxW) of pixels the projector cannot light: the SL shadow.

    The projector sits ``b`` to the left of the depth camera (seen from behind it), so a
    foreground edge hides the band of background to its right, f*b*(1/z_fg - 1/z_bg) pixels wide.
    """
    d = np.asarray(depth, dtype=np.float32)
    inv = np.where(np.isfinite(d) & (d > 0), 1.0 / np.where(d > 0, d, 1.0), 0.0).astype(np.float32)
    fb = np.float32(model.focal_baseline_px_m)
    shadow = np.zeros(d.shape, dtype=bool)
    w = d.shape[1]
    for s in range(1, min(model.max_shadow_px, w - 1) + 1):
        # pixel (i, j) is shadowed by (i, j - s) when the disparity gap covers s pixels
        gap = (inv[:, :-s] - inv[:, s:]) * fb
        shadow[:, s:] |= gap >= s
    return shadow & np.isfinite(d)


def edge_dropout(depth: np.ndarray, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Mask of pixels at depth discontinuities that lose their depth (with probability p)."""
    import cv2

    d = np.asarray(depth, dtype=np.float32)
    far = np.where(np.isfinite(d), d, np.float32(10.0))
    k = np.ones((3, 3), np.uint8)
    jump = cv2.dilate(far, k) - cv2.erode(far, k)
    edge = jump > model.edge_jump_m
    drop = edge & (rng.random(d.shape) < model.edge_dropout_p)
    return drop


def flying_pixels(depth: np.ndarray, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Depth (float32 m, NaN nothing) with flying pixels: at a depth jump larger than
    ``edge_jump_m`` within 3x3, each pixel with probability ``flying_pixel_p`` takes
    ``a * near + (1 - a) * far`` with a ~ U(0, 1) (near / far: the 3x3 min / max)."""
    import cv2

    d = np.asarray(depth, dtype=np.float32)
    finite = np.isfinite(d)
    k = np.ones((3, 3), np.uint8)
    near = cv2.erode(np.where(finite, d, np.float32(np.inf)), k)
    far = cv2.dilate(np.where(finite, d, np.float32(-np.inf)), k)
    edge = np.isfinite(near) & np.isfinite(far) & (far - near > model.edge_jump_m)
    pick = edge & (rng.random(d.shape) < model.flying_pixel_p)
    a = rng.random(d.shape).astype(np.float32)
    out = d.copy()
    out[pick] = (a * near + (1 - a) * far)[pick]
    return out


def speckle_mask(shape: tuple[int, int], model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Mask of ``model.speckle_holes`` random elliptic blobs (glints, low-texture dropouts)."""
    import cv2

    mask = np.zeros(shape, dtype=np.uint8)
    for _ in range(model.speckle_holes):
        c = (int(rng.integers(0, shape[1])), int(rng.integers(0, shape[0])))
        ax = (max(1, int(rng.exponential(model.speckle_radius_px))), max(1, int(rng.exponential(model.speckle_radius_px))))
        cv2.ellipse(mask, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return mask.astype(bool)


def apply_depth_effects(depth: np.ndarray, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Clean depth (float32 m, NaN = nothing) to what the sensor reports (float32 m, NaN invalid).

    Order: shadows and edge dropout are decided on the clean geometry, then flying pixels
    (when ``flying_pixel_p`` > 0), noise and quantisation, then the range gate
    [min_range_m, max_range_m].
    """
    clean = np.asarray(depth, dtype=np.float32)
    invalid = ~np.isfinite(clean)
    if model.shadow:
        invalid |= projector_shadow(clean, model)
    if model.edge_dropout_p > 0:
        invalid |= edge_dropout(clean, model, rng)
    if model.speckle_holes > 0:
        invalid |= speckle_mask(clean.shape, model, rng)
    if model.flying_pixel_p > 0:
        clean = flying_pixels(clean, model, rng)
    out = quantise_depth(clean, model, rng)
    out[invalid] = np.nan
    out[~((out >= model.min_range_m) & (out <= model.max_range_m))] = np.nan
    return out


def shift_image(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Translate ``img`` by (dx, dy) pixels (right, down), replicating the border."""
    import cv2

    h, w = img.shape[:2]
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    interp = cv2.INTER_NEAREST if float(dx).is_integer() and float(dy).is_integer() else cv2.INTER_LINEAR
    return cv2.warpAffine(img, m, (w, h), flags=interp, borderMode=cv2.BORDER_REPLICATE)


def jpeg_roundtrip(rgb: np.ndarray, quality: int) -> np.ndarray:
    """Encode ``rgb`` (uint8 HxWx3) as JPEG at ``quality`` and decode it (block artefacts)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes a valid uint8 image
        return rgb
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])


def apply_color_effects(rgb: np.ndarray, model: SensorModel, rng: np.random.Generator,
                        gain: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """Clean colour (uint8 RGB) to camera colour: per-channel gain (auto exposure / white
    balance drift), misregistration against depth, sensor noise and JPEG artefacts."""
    img = np.asarray(rgb, dtype=np.float32) * np.asarray(gain, dtype=np.float32)
    if model.color_noise_sigma > 0:
        img += rng.normal(0.0, model.color_noise_sigma, img.shape).astype(np.float32)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    dx, dy = model.misregistration_px
    if dx or dy:
        out = shift_image(out, dx, dy)
    if model.jpeg_quality > 0:
        out = jpeg_roundtrip(out, model.jpeg_quality)
    return out
