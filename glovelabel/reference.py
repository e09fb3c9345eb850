"""The thesis's §3.2 labelling of one RGBD frame, written plainly, to read the method in one place.

:class:`glovelabel.label.Labeller` computes the same labels faster (windows around the masks,
the chroma gate, a box-count median) and adds refinements; with
``LabelParams(refine="none", adapt=False, colour="box")`` its labels equal
:func:`label_reference`'s (tests/glovelabel/test_reference.py checks that on seeded frames).

Units: colour uint8 HxWx3 RGB; depth float32 HxW metres, NaN invalid; HSV in OpenCV units
(H 0..179, S and V 0..255); a range with ``h_lo > h_hi`` wraps through red.
"""

from __future__ import annotations

import cv2
import numpy as np

from glovelabel.camera import DEPTH_MAX_M, DEPTH_MIN_M
from glovelabel.colour import ColourModel, HSVRange


def in_range(hsv: np.ndarray, r: HSVRange) -> np.ndarray:
    """HxW uint8 mask, 255 where the HSV pixel lies in the box ``r`` (hue wrapping through red)."""
    lo, hi = (r.h_lo, r.s_lo, r.v_lo), (r.h_hi, r.s_hi, r.v_hi)
    if r.h_lo <= r.h_hi:
        return cv2.inRange(hsv, lo, hi)
    return cv2.inRange(hsv, lo, (179, r.s_hi, r.v_hi)) | cv2.inRange(hsv, (0, r.s_lo, r.v_lo), hi)


def largest_component(mask: np.ndarray) -> np.ndarray:
    """HxW bool: the largest 8-connected component of a uint8 mask (all False when it is empty)."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    return lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def label_reference(rgb: np.ndarray, depth: np.ndarray, model: ColourModel, median_ksize: int = 5,
                    depth_min_m: float = DEPTH_MIN_M, depth_max_m: float = DEPTH_MAX_M) -> np.ndarray:
    """§3.2: the segmentation map S (HxW uint8: 0 background, 1 left hand, 2 right hand).

    1. J_RGB -> J_HSV; thresholded by the ranges R_L, R_R into the masks M_L, M_R;
    2. each mask median-blurred (``median_ksize`` pixels, odd), its largest component kept;
    3. S from both; pixels in both masks are background, and so are pixels whose depth is
       outside R_D = [``depth_min_m``, ``depth_max_m``] metres or NaN.
    """
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    m_l, m_r = (largest_component(cv2.medianBlur(in_range(hsv, r), median_ksize) if median_ksize > 1
                                  else in_range(hsv, r))
                for r in (model.left, model.right))
    s = np.zeros(depth.shape, np.uint8)
    s[m_l] = 1
    s[m_r] = 2
    s[m_l & m_r] = 0
    with np.errstate(invalid="ignore"):
        in_rd = (depth >= depth_min_m) & (depth <= depth_max_m)  # NaN compares False
    s[~in_rd] = 0
    return s
