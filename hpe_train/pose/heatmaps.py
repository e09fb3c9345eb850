"""Ground-truth heatmaps of §6.6: 24x24 per joint, one-pixel peak, 3x3 Gaussian blur."""

from __future__ import annotations

import numpy as np

HM_PX = 24


def crop_to_hm(crop_px: np.ndarray, crop_size: int = 96, hm_size: int = HM_PX) -> np.ndarray:
    """Crop pixel coordinates (pixel centres at integers) -> heatmap pixel coordinates."""
    r = crop_size / hm_size
    return (np.asarray(crop_px, np.float64) + 0.5) / r - 0.5


def make_heatmaps(crop_px: np.ndarray, crop_size: int = 96, hm_size: int = HM_PX) -> np.ndarray:
    """(J, 2) crop pixels (u, v) at ``crop_size`` -> (J, hm_size, hm_size) float32 heatmaps.

    The peak pixel is the rounded heatmap coordinate of the joint, set to 1 before the 3x3
    Gaussian blur (OpenCV's sigma for ksize 3: weights 1/4, 1/2, 1/4); a joint outside the crop
    gets an all-zero map.
    """
    import cv2

    hm_uv = np.rint(crop_to_hm(crop_px, crop_size, hm_size)).astype(np.int64)
    j = len(hm_uv)
    maps = np.zeros((hm_size, hm_size, j), np.float32)
    inside = (hm_uv >= 0).all(1) & (hm_uv < hm_size).all(1)
    idx = np.nonzero(inside)[0]
    maps[hm_uv[idx, 1], hm_uv[idx, 0], idx] = 1.0
    # cv2 blurs every channel of an (H, W, C) array in one call (C <= 512).
    maps = cv2.GaussianBlur(maps, (3, 3), 0, borderType=cv2.BORDER_CONSTANT)
    if maps.ndim == 2:
        maps = maps[:, :, None]
    return np.ascontiguousarray(maps.transpose(2, 0, 1))


def heatmap_argmax(maps: np.ndarray) -> np.ndarray:
    """(J, H, W) heatmaps -> (J, 2) integer (u, v) of each map's maximum."""
    j, h, w = maps.shape
    flat = maps.reshape(j, -1).argmax(1)
    return np.stack([flat % w, flat // w], axis=1)


def make_heatmaps_torch(crop_px, crop_size: int = 96, hm_size: int = HM_PX):
    """Batched :func:`make_heatmaps` on the training device: (B, J, 2) crop pixels -> (B, J, H, H).

    Built in the training loop rather than in the loader so workers do not ship 48 kB of
    mostly-zero maps per sample; identical to the NumPy version (same rounding, same kernel).
    """
    import torch
    import torch.nn.functional as F

    b, j, _ = crop_px.shape
    hm = torch.round((crop_px.float() + 0.5) / (crop_size / hm_size) - 0.5).long()
    inside = ((hm >= 0) & (hm < hm_size)).all(-1).reshape(-1)
    maps = torch.zeros(b * j, hm_size * hm_size, device=crop_px.device)
    flat = (hm[..., 1] * hm_size + hm[..., 0]).reshape(-1)
    rows = torch.arange(b * j, device=crop_px.device)
    maps[rows[inside], flat[inside]] = 1.0
    k1 = torch.tensor([0.25, 0.5, 0.25], device=crop_px.device)
    kernel = (k1[:, None] * k1[None, :]).view(1, 1, 3, 3)
    out = F.conv2d(maps.view(b * j, 1, hm_size, hm_size), kernel, padding=1)
    return out.view(b, j, hm_size, hm_size)
