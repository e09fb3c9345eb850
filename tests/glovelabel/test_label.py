import functools
import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from glovelabel.colour import ColourModel, HSVRange
from glovelabel.errors import ConfigError
from glovelabel.chroma_gate import build_table
from glovelabel.label import Labeller, LabelParams, confusion, f1_scores, label_frame

_spec = importlib.util.spec_from_file_location("c2_blobs", Path(__file__).parent / "ingest" / "blobs.py")
blobs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blobs)

cv2.setNumThreads(1)
MODEL = ColourModel(HSVRange(52, 68, 120, 255, 100, 255), HSVRange(174, 7, 120, 255, 100, 255))


def _f1(pred, truth):
    return f1_scores(confusion(pred, truth))


THESIS = LabelParams(refine="none", adapt=False, colour="box")  # exactly §3.2


def test_blob_scene_is_labelled_per_section_3_2():
    rgb, depth, truth = blobs.scene()
    lab = label_frame(rgb, depth, MODEL, THESIS)
    # the default refinements (depth snapping) only remove the blur's overshoot onto the wall
    default = label_frame(rgb, depth, MODEL)
    assert ((default != lab) <= (lab > 0) & (truth == 0)).all()
    assert lab.dtype == np.uint8 and lab.shape == truth.shape
    assert set(np.unique(lab)) == {0, 1, 2}
    f1 = _f1(lab, truth)
    assert f1[1] > 0.97 and f1[2] > 0.97, f1


def test_only_largest_component_is_kept():
    rgb, depth, truth = blobs.scene()
    # a small second green blob (a distractor) must not be labelled
    cv2.circle(rgb, (20, 20), 8, blobs.hsv_to_rgb(blobs.GREEN), -1)
    depth[10:31, 10:31] = 0.6
    lab = label_frame(rgb, depth, MODEL, THESIS)
    assert (lab[12:29, 12:29] == 0).all()
    assert _f1(lab, truth)[1] > 0.97


def test_overlap_is_background():
    rgb, depth, truth = blobs.scene()
    both = ColourModel(MODEL.left, MODEL.left)  # the same range for both gloves: every pixel overlaps
    lab = label_frame(rgb, depth, both, THESIS)
    assert (lab == 0).all()


def test_depth_outside_range_or_nan_is_background():
    rgb, depth, truth = blobs.scene()
    depth[:, : depth.shape[1] // 2] = np.nan  # right glove (image left) has no depth
    depth[: depth.shape[0] // 2, depth.shape[1] // 2:] = 2.0  # upper half of left glove beyond 1.5 m
    lab = label_frame(rgb, depth, MODEL)
    assert not (lab == 2).any()
    assert not (lab[: depth.shape[0] // 2] == 1).any()
    assert (lab[depth.shape[0] // 2:] == 1).sum() > 0.9 * (truth[depth.shape[0] // 2:] == 1).sum()
    near = LabelParams(depth_min_m=0.7)
    assert not label_frame(rgb, blobs.scene()[1], MODEL, near)[truth > 0].any()  # gloves at 0.6 m < 0.7 m


def test_median_blur_fills_pepper_holes():
    rgb, depth, truth = blobs.scene()
    rng = np.random.default_rng(1)
    pepper = (rng.random(truth.shape) < 0.08) & (truth == 1)  # specular / dark pixels inside the glove
    rgb[pepper] = (120, 120, 120)
    raw = label_frame(rgb, depth, MODEL, LabelParams(median_ksize=1))
    blurred = label_frame(rgb, depth, MODEL)
    assert (raw[pepper] == 1).sum() == 0
    assert (blurred[pepper] == 1).sum() > 0.95 * pepper.sum()
    assert _f1(blurred, truth)[1] > _f1(raw, truth)[1] > 0.9


def test_depth_refinement_drops_colour_bleeding_onto_wall():
    rgb, depth, truth = blobs.scene()
    # a green fringe around the left glove whose depth is the wall's (1.2 m): colour bleeding
    ring = cv2.dilate((truth == 1).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    fringe = ring & (truth == 0)
    rgb[fringe] = blobs.hsv_to_rgb(blobs.GREEN)
    plain = label_frame(rgb, depth, MODEL, LabelParams(refine="none"))
    snapped = label_frame(rgb, depth, MODEL, LabelParams(refine="depth", depth_tol_m=0.1))
    assert (plain[fringe] == 1).sum() > 0.5 * fringe.sum()
    assert (snapped[fringe] == 1).sum() == 0
    assert _f1(snapped, truth)[1] > _f1(plain, truth)[1]


def test_depth_snap_median_ignores_invalid_depth():
    # most of the blob has no depth (NaN): the median must come from the valid pixels, not be
    # dragged to the far end (cv2.calcHist counts NaN in its last bin unless masked out)
    from glovelabel.label import _depth_snap

    d = np.full((40, 50), np.nan, np.float32)
    d[:, :20] = 0.55
    d[:, 20:24] = 0.95  # a sliver of something 40 cm behind
    m = np.ones(d.shape, np.uint8)
    (_, _, _, _), kept = _depth_snap(((0, 0, 50, 40), m), d, 0.10)
    assert kept.dtype == np.uint8 and kept[:, :20].all() and not kept[:, 20:].any()


def test_grabcut_refinement_keeps_the_glove():
    rgb, depth, truth = blobs.scene()
    lab = label_frame(rgb, depth, MODEL, LabelParams(refine="grabcut"))
    f1 = _f1(lab, truth)
    assert f1[1] > 0.9 and f1[2] > 0.9, f1


def test_temporal_option_follows_the_tracked_blob():
    rgb, depth, truth = blobs.scene()
    lb = Labeller(MODEL, LabelParams(temporal=True))
    lb.label(rgb, depth)
    # next frame: a bigger green distractor appears far from the hand
    rgb2, depth2 = rgb.copy(), depth.copy()
    cv2.rectangle(rgb2, (0, 0), (60, 239), blobs.hsv_to_rgb(blobs.GREEN), -1)
    depth2[:, :61] = 0.6
    tracked = lb.label(rgb2, depth2)
    largest = label_frame(rgb2, depth2, MODEL)
    assert _f1(tracked, truth)[1] > 0.97
    assert _f1(largest, truth)[1] < 0.5


def test_adaptation_follows_a_darkening_glove():
    frames = []
    lb = Labeller(MODEL, LabelParams(adapt=True, adapt_rate=0.5, colour="box"))
    for i, v in enumerate(range(190, 80, -10)):  # the glove darkens by 10 V per frame
        rgb, depth, truth = blobs.scene(left_hsv=(60, 200, v), seed=i)
        frames.append(lb.label(rgb, depth))
    fixed = label_frame(rgb, depth, MODEL, LabelParams(colour="box"))
    assert _f1(frames[-1], truth)[1] > 0.95
    assert _f1(fixed, truth)[1] < 0.5  # V 80 is below the seeded v_lo 100
    assert lb.current_ranges[0].v_lo < MODEL.left.v_lo


@pytest.mark.parametrize("v", [70, 90, 255])
def test_chroma_colour_keeps_a_glove_that_darkens_or_brightens(v):
    # the seeded box is V 100..255 (darkening to 70 fails it); the chroma model's V bound is
    # v_floor x 100 = 60, with no adaptation and no state
    rgb, depth, truth = blobs.scene(left_hsv=(60, 200, v), seed=3)
    box = _f1(label_frame(rgb, depth, MODEL, LabelParams(colour="box")), truth)[1]
    chroma = _f1(label_frame(rgb, depth, MODEL), truth)[1]
    assert chroma > 0.95
    assert (box < 0.5) == (v < MODEL.left.v_lo)


def test_chroma_range_opens_v_above_and_relaxes_the_floors():
    from glovelabel.colour import chroma_range

    r = chroma_range(HSVRange(170, 8, 120, 200, 100, 230), v_floor=0.5, s_floor=0.75)
    assert (r.h_lo, r.h_hi, r.s_lo, r.s_hi, r.v_lo, r.v_hi) == (170, 8, 90, 200, 50, 255)
    with pytest.raises(ConfigError):
        LabelParams(v_floor=0)
    with pytest.raises(ConfigError):
        LabelParams(colour="rgb")


def test_bad_params_and_shapes():
    with pytest.raises(ConfigError, match="odd"):
        LabelParams(median_ksize=4)
    with pytest.raises(ConfigError, match="refine"):
        LabelParams(refine="magic")
    rgb, depth, _ = blobs.scene()
    with pytest.raises(ConfigError, match="same pixel grid"):
        label_frame(rgb, depth[:100], MODEL)


def test_f1_from_global_confusion():
    truth = np.array([[0, 1, 1, 2]])
    pred = np.array([[0, 1, 0, 2]])
    c = confusion(pred, truth)
    assert c.tolist() == [[1, 0, 0], [1, 1, 0], [0, 0, 1]]
    f1 = f1_scores(c)
    assert f1[1] == pytest.approx(2 / 3) and f1[2] == 1.0


def _reference_3_2(rgb, depth, model, p):
    """§3.2 written out on the full frame, no bounding boxes: the Labeller's box-restricted fast
    path must give exactly this (with refine="none")."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    out = np.zeros(depth.shape, np.uint8)
    for side, rng in ((1, model.left), (2, model.right)):
        m = cv2.medianBlur(rng.mask_u8(hsv), p.median_ksize)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n > 1:
            out[lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))] += side
    out[out == 3] = 0
    with np.errstate(invalid="ignore"):
        out[~((depth >= p.depth_min_m) & (depth <= p.depth_max_m))] = 0
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_box_restricted_labelling_equals_the_full_frame_reference(seed):
    rng = np.random.default_rng(seed)
    rgb, depth, _ = blobs.scene()
    h, w = depth.shape
    for _ in range(6):  # distractors of both glove colours, some overlapping the gloves
        colour = blobs.GREEN if rng.random() < 0.5 else blobs.RED
        cv2.circle(rgb, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(3, 25)),
                   blobs.hsv_to_rgb(colour), -1)
    depth[rng.random(depth.shape) < 0.05] = np.nan
    depth[: h // 3, : w // 3] = 2.0  # beyond R_D
    got = label_frame(rgb, depth, MODEL, THESIS)
    want = _reference_3_2(rgb, depth, MODEL, THESIS)
    assert want.any() and np.array_equal(got, want)


@pytest.mark.parametrize("shape", [(1, 1), (4, 1), (1, 4), (2, 2)])
@pytest.mark.parametrize("refine", ["none", "depth"])
def test_tiny_blobs_are_labelled_whole(shape, refine):
    # OpenCV's binding reads a 1x1 or 4x1 array beside a number as the Scalar itself: a blob
    # with such a bounding box once raised (1x1) or lost 3 of its 4 pixels (4x1)
    h, w = shape
    rgb = np.zeros((30, 40, 3), np.uint8)
    rgb[10:10 + h, 20:20 + w] = blobs.hsv_to_rgb(blobs.GREEN)
    depth = np.full((30, 40), 0.6, np.float32)
    lab = label_frame(rgb, depth, MODEL, LabelParams(median_ksize=1, refine=refine))
    want = np.zeros((30, 40), np.uint8)
    want[10:10 + h, 20:20 + w] = 1
    assert np.array_equal(lab, want)


@pytest.mark.parametrize("refine", ["none", "depth", "grabcut"])
def test_labels_from_uint16_depth_equal_labels_from_metres(refine):
    # the integer path converts only the windows around the gloves to metres
    from glovelabel.camera import depth_from_uint16
    from glovelabel.shards import depth_to_raw

    rgb, depth, _ = blobs.scene()
    rng = np.random.default_rng(3)
    depth[rng.random(depth.shape) < 0.05] = np.nan
    depth[:40, :] = 1.7  # beyond R_D
    raw = depth_to_raw(depth, 0.001)
    metres = depth_from_uint16(raw, 0.001)
    p = LabelParams(refine=refine)
    want = label_frame(rgb, metres, MODEL, p)
    assert want.any()
    got = Labeller(MODEL, p).label(rgb, raw, 0.001)
    assert np.array_equal(got, want)
    with pytest.raises(ConfigError):
        Labeller(MODEL, p).label(rgb, metres, 0.001)


GATE_RANGES = (MODEL.left, MODEL.right, HSVRange(100, 130, 40, 200, 30, 220))  # the red one wraps


def _yuv_table() -> np.ndarray:
    """RGB of every (Y, U, V), shape 256x256x256x3, built independently of chroma_gate.build_table: one
    512x512 I420 frame per Y value, chroma (U, V) = (row, column) of the 256x256 chroma plane."""
    u, v = np.meshgrid(np.arange(256, dtype=np.uint8), np.arange(256, dtype=np.uint8), indexing="ij")
    table = np.empty((256, 256, 256, 3), np.uint8)
    for y in range(256):
        i420 = np.concatenate([np.full(512 * 512, y, np.uint8), u.reshape(-1), v.reshape(-1)]).reshape(768, 512)
        table[y] = cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)[::2, ::2]
    return table


@pytest.fixture(scope="module")
def yuv_table():
    return _yuv_table()


def test_chroma_gate_is_exact_over_all_yuv_triples(yuv_table):
    gate = build_table(GATE_RANGES)
    assert np.array_equal(build_table(GATE_RANGES, threads=1), gate)  # the split over threads is the same
    hsv = cv2.cvtColor(yuv_table.reshape(256, -1, 3), cv2.COLOR_RGB2HSV).reshape(256, 65536, 3)
    for i, r in enumerate(GATE_RANGES):
        # bit i of pair U*256+V <=> some Y passes range i
        want = r.mask_u8(hsv).any(axis=0)
        got = (gate & (1 << i)) > 0
        assert want.any() and not want.all()
        assert np.array_equal(got, want), r


@pytest.mark.parametrize("h,w", [(6, 646), (480, 640), (2, 2)])
def test_i420_conversion_is_a_function_of_each_pixels_yuv(yuv_table, h, w):
    # the gate assumes OpenCV's I420 -> RGB gives a pixel the RGB of its own Y and its 2x2
    # block's (U, V), whatever the frame size and position (SIMD body or scalar tail)
    from glovelabel.chroma_gate import chroma_pairs

    rng = np.random.default_rng(h * w)
    i420 = rng.integers(0, 256, (h * 3 // 2, w), dtype=np.uint8)
    rgb = cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)
    k = np.repeat(np.repeat(chroma_pairs(i420), 2, axis=0), 2, axis=1)
    want = yuv_table.reshape(256, 65536, 3)[i420[:h].astype(np.intp), k.astype(np.intp)]
    assert np.array_equal(rgb, want)


def _i420_scene(seed: int):
    rgb, depth, _ = blobs.scene()
    rng = np.random.default_rng(seed)
    h, w = depth.shape
    for _ in range(8):  # clutter in both glove colours, some of it tiny
        colour = blobs.GREEN if rng.random() < 0.5 else blobs.RED
        cv2.circle(rgb, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(0, 20)),
                   blobs.hsv_to_rgb(colour), -1)
    rgb = np.clip(rgb + rng.normal(0, 6, rgb.shape), 0, 255).astype(np.uint8)
    depth[rng.random(depth.shape) < 0.05] = np.nan
    return rgb, depth


def _model_gate(params: LabelParams = LabelParams()):
    """The chroma gate of the ranges ``params`` tests of MODEL, built once per ranges (~45 ms)."""
    return _gate_of(params.ranges(MODEL))


@functools.lru_cache(maxsize=4)
def _gate_of(ranges):
    return build_table(ranges)


def _separate(i420):
    """The planes of a (3H/2) x W I420 array as I420Planes of separate copies."""
    from glovelabel.camera import I420Planes, i420_planes

    return I420Planes(*(np.array(p) for p in i420_planes(i420)))


def _as_decoded(rgb):
    """(RGB, I420) as a decoder gives them: the RGB is the conversion of the planes."""
    i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
    return cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420), i420


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("params", [LabelParams(), THESIS, LabelParams(median_ksize=1), LabelParams(temporal=True),
                                    LabelParams(refine="grabcut"), LabelParams(adapt=True)])
def test_labels_gated_by_the_i420_chroma_equal_the_full_frame_labels(seed, params):
    from glovelabel.shards import depth_to_raw

    rgb, depth = _i420_scene(seed)
    full, gated, planes_only, planes_sep, unbuilt = (Labeller(MODEL, params) for _ in range(5))
    for lb in (gated, planes_only, planes_sep):
        lb._gate = _model_gate(params)  # built: label() uses it (see the test below for before it is)
    raw = depth_to_raw(depth, 0.001)
    for step in range(3):  # a short sequence, for the temporal and adaptive state
        frame, i420 = _as_decoded(np.roll(rgb, 7 * step, axis=1))
        want = full.label(frame, raw, 0.001)
        got = gated.label(frame, raw, 0.001, i420=i420)
        assert want.any()
        assert np.array_equal(got, want)
        # from the planes alone (no RGB frame): the boxes are converted from their own planes,
        # given as one array or as three separate planes (a decoder's buffers)
        assert np.array_equal(planes_only.label(None, raw, 0.001, i420=i420), want)
        assert np.array_equal(planes_sep.label(None, raw, 0.001, i420=_separate(i420)), want)
        assert np.array_equal(unbuilt.label(None, raw, 0.001, i420=i420), want)  # whatever the gate's state


@pytest.mark.parametrize("band", [1, 3, 32])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_banded_hsv_test_of_scattered_candidates_gives_the_same_labels(seed, band, monkeypatch):
    # the gate's candidates tested band by band (what scattered clutter gets) must give the
    # full-frame labels exactly; forced here for every box, with bands down to one block row
    import glovelabel.chroma_gate as gate_mod
    from glovelabel.shards import depth_to_raw

    monkeypatch.setattr(gate_mod, "_BAND", band)
    monkeypatch.setattr(gate_mod, "_SPARSE", 2.0)  # every box counts as sparse
    rgb, depth = _i420_scene(seed)
    raw = depth_to_raw(depth, 0.001)
    full, banded = Labeller(MODEL), Labeller(MODEL)
    banded._gate = _model_gate()
    calls = []
    real = Labeller._hsv_mask
    monkeypatch.setattr(Labeller, "_hsv_mask", lambda self, *a: calls.append(a[-2:]) or real(self, *a))
    for step in range(3):
        frame, i420 = _as_decoded(np.roll(rgb, 11 * step, axis=1))
        want = full.label(frame, raw, 0.001)
        assert want.any()
        assert np.array_equal(banded.label(None, raw, 0.001, i420=i420), want)
        assert np.array_equal(banded.label(frame, raw, 0.001, i420=i420), want)
    assert len(calls) > 12  # more boxes than one per glove and call: the bands ran
    assert max(h for _, h in calls) <= 2 * band


def test_labelling_does_not_wait_for_the_gate():
    rgb, depth = _i420_scene(1)
    frame, i420 = _as_decoded(rgb)
    want = Labeller(MODEL).label(frame, depth)
    lb = Labeller(MODEL)
    assert lb._gate is None
    got = lb.label(None, depth, i420=i420)  # full-frame path; the build starts in the background
    assert np.array_equal(got, want) and lb._gate_started
    gate = lb.chroma_gate()  # waits for that build (not a second one)
    assert gate is lb._gate and gate.shape == (65536,)
    assert np.array_equal(lb.label(None, depth, i420=i420), want)  # now gated


def test_labelling_from_planes_alone_checks_them():
    rgb, depth = _i420_scene(0)
    _, i420 = _as_decoded(rgb)
    lb = Labeller(MODEL)
    with pytest.raises(ConfigError, match="needs the RGB colour or the I420 planes"):
        lb.label(None, depth)
    with pytest.raises(ConfigError, match="do not fit"):
        lb.label(None, depth[:-2], i420=i420)


def test_gated_labelling_of_tiny_blobs_and_empty_frames():
    # a glove of 1x1 .. 4x1 pixels (set in the planes: the green chroma on the blocks, the
    # green luma only on the glove's pixels), and frames with no candidate chroma at all
    g = cv2.cvtColor(np.full((2, 2, 3), blobs.hsv_to_rgb(blobs.GREEN), np.uint8), cv2.COLOR_RGB2YUV_I420)
    gy, gu, gv = g[0, 0], g[2, 0], g[2, 1]
    for h, w in [(1, 1), (4, 1), (1, 4), (2, 3)]:
        i420 = np.full((45, 40), 128, np.uint8)
        i420[:30] = 16
        y0, x0 = 11, 21
        i420[y0:y0 + h, x0:x0 + w] = gy
        u = i420[30:].reshape(-1)[:300].reshape(15, 20)
        v = i420[30:].reshape(-1)[300:].reshape(15, 20)
        u[y0 // 2:(y0 + h + 1) // 2, x0 // 2:(x0 + w + 1) // 2] = gu
        v[y0 // 2:(y0 + h + 1) // 2, x0 // 2:(x0 + w + 1) // 2] = gv
        rgb = cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)
        depth = np.full((30, 40), 0.6, np.float32)
        # the seeded box: the black (Y 16) pixels sharing the glove's blocks convert to HSV
        # (60, 255, 62), below the box's V 100 but above the chroma model's floor 0.6 x 100
        lb = Labeller(MODEL, LabelParams(median_ksize=1, colour="box"))
        lb.chroma_gate()
        want = lb.label(rgb, depth)
        assert np.count_nonzero(want) == h * w
        assert np.array_equal(lb.label(rgb, depth, i420=i420), want)
    grey = np.full((32, 48, 3), 128, np.uint8)
    i420 = cv2.cvtColor(grey, cv2.COLOR_RGB2YUV_I420)
    lb = Labeller(MODEL)
    lb.chroma_gate()
    lab = lb.label(cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420), np.full((32, 48), 0.6, np.float32), i420=i420)
    assert lab.shape == (32, 48) and not lab.any()


def test_depth_snap_median_bin_equals_one_cumsum_over_all_bins():
    # _depth_snap finds the median's 1 mm bin block by block; one cumsum over the 16384 bins
    # (written out here) must pick the same bin, so the same pixels are kept
    from glovelabel.label import _depth_snap

    rng = np.random.default_rng(5)
    for trial in range(60):
        h, w = (int(v) for v in rng.integers(1, 70, 2))
        d = (rng.random() * 3 + rng.random((h, w)) * rng.random() * 4).astype(np.float32)
        d[rng.random((h, w)) < 0.1] = np.nan
        if trial % 7 == 0:
            d[rng.random((h, w)) < 0.3] = 20.0  # beyond the histogram
        m = (rng.random((h, w)) < 0.7).astype(np.uint8) * np.uint8(255)
        valid = cv2.bitwise_and(cv2.compare(d, d, cv2.CMP_EQ), m)
        cum = np.cumsum(cv2.calcHist([d], [0], valid, [16384], [0.0, 16.384]).ravel())
        got = _depth_snap(((0, 0, w, h), m), d, 0.1)[1]
        if cum[-1] <= 0:
            assert got is m
            continue
        med = (int(np.searchsorted(cum, cum[-1] / 2.0)) + 0.5) * 16.384 / 16384
        want = cv2.bitwise_and(m, cv2.inRange(d, med - 0.1, med + 0.1))
        assert np.array_equal(got, want), trial


def test_params_of_a_shard_from_before_the_colour_option_keep_the_box():
    from glovelabel.label import LabelParams

    assert LabelParams.from_dict({"median_ksize": 5}).colour == "box"  # what labelled it then
    assert LabelParams.from_dict(LabelParams().to_dict()) == LabelParams()  # a new shard: as written
