"""The Labeller's fast paths give exactly the plain §3.2 reference (glovelabel.reference)."""

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from glovelabel.chroma_gate import build_table
from glovelabel.colour import ColourModel, HSVRange
from glovelabel.label import Labeller, LabelParams
from glovelabel.reference import in_range, label_reference

_spec = importlib.util.spec_from_file_location("ref_blobs", Path(__file__).parent / "ingest" / "blobs.py")
blobs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blobs)

cv2.setNumThreads(1)
MODEL = ColourModel(HSVRange(52, 68, 120, 255, 100, 255), HSVRange(174, 7, 120, 255, 100, 255))
THESIS = LabelParams(refine="none", adapt=False, colour="box")  # exactly §3.2


def _scene(seed: int):
    """The blob scene with seeded clutter of both glove colours (some touching the gloves),
    pixel noise, holes in the depth and a part beyond R_D: decoded as a decoder gives it."""
    rng = np.random.default_rng(seed)
    rgb, depth, _ = blobs.scene()
    h, w = depth.shape
    for _ in range(8):
        colour = blobs.GREEN if rng.random() < 0.5 else blobs.RED
        cv2.circle(rgb, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(2, 25)),
                   blobs.hsv_to_rgb(colour), -1)
    rgb = np.clip(rgb + rng.normal(0, 6, rgb.shape), 0, 255).astype(np.uint8)
    depth[rng.random(depth.shape) < 0.05] = np.nan
    depth[: h // 3, : w // 3] = 2.0
    i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
    return cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420), depth, i420


def test_in_range_wraps_through_red():
    hsv = np.array([[[178, 200, 200], [3, 200, 200], [10, 200, 200], [176, 200, 90]]], np.uint8)
    assert in_range(hsv, MODEL.right).tolist() == [[255, 255, 0, 0]]


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("ksize", [1, 5, 7])
def test_every_fast_path_equals_the_reference(seed, ksize):
    from glovelabel.shards import depth_to_raw

    rgb, depth, i420 = _scene(seed)
    p = LabelParams(median_ksize=ksize, refine="none", adapt=False, colour="box")
    want = label_reference(rgb, depth, MODEL, ksize)
    assert (want == 1).sum() > 500 and (want == 2).sum() > 500
    assert np.array_equal(Labeller(MODEL, p).label(rgb, depth), want)
    # the uint16 path (metres only around the gloves) and the chroma gate (HSV only where a glove can pass)
    raw = depth_to_raw(depth, 0.001)
    want16 = label_reference(rgb, raw.astype(np.float32) * np.float32(0.001) * np.where(raw > 0, 1, np.nan),
                             MODEL, ksize)
    gated = Labeller(MODEL, p)
    gated._gate = build_table((MODEL.left, MODEL.right))
    assert np.array_equal(gated.label(rgb, raw, 0.001, i420=i420), want16)
    assert np.array_equal(gated.label(None, raw, 0.001, i420=i420), want16)


def test_reference_on_a_synthetic_frame():
    # a rendered frame (160x120) with the model seeded from its ground truth: the reference
    # labels the gloves, and the fast path agrees pixel for pixel
    from glovelabel.colour import seed_from_rectangles
    from glovelabel.synth.scene import DEFAULT_INTRINSICS, SyntheticSequence

    f = SyntheticSequence("easy", 1, 4, DEFAULT_INTRINSICS.scaled(0.25)).frame(0)
    rects = []
    for v in (1, 2):
        ys, xs = np.nonzero(f.labels == v)
        rects.append((int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1))
    model = seed_from_rectangles([f.color], [rects[0]], [rects[1]], [f.depth])
    want = label_reference(f.color, f.depth, model)
    for v in (1, 2):
        tp = np.count_nonzero((want == v) & (f.labels == v))
        assert tp > 0.6 * np.count_nonzero(f.labels == v)
    assert np.array_equal(Labeller(model, THESIS).label(f.color, f.depth), want)
