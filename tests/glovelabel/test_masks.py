import cv2
import numpy as np
import pytest

from glovelabel import masks
from glovelabel.masks import BACKGROUND, LEFT, RIGHT

cv2.setNumThreads(1)


def _u8(a):
    return np.asarray(a, np.uint8) * np.uint8(255)


@pytest.mark.parametrize("ksize", [1, 3, 5, 7, 15, 17])
def test_median_blur_equals_cv2_median_blur(ksize):
    # the box count (ksize <= 15) and the cv2.medianBlur route (above) both equal cv2.medianBlur
    rng = np.random.default_rng(ksize)
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(1, 60, 2))
        m = (rng.random((h, w)) < rng.random()).astype(np.uint8) * np.uint8(255)
        want = m if ksize == 1 else cv2.medianBlur(m, ksize)
        assert np.array_equal(masks.median_blur(m, ksize), want), (h, w)


@pytest.mark.parametrize("shape", [(1, 1), (4, 1), (1, 4)])
def test_median_blur_of_tiny_masks(shape):
    # OpenCV's binding reads 1x1 and 4x1 arrays beside a number as the Scalar itself
    m = np.full(shape, 255, np.uint8)
    out = masks.median_blur(m, 3)
    assert out.shape == shape and out.dtype == np.uint8 and (out == 255).all()


def test_nonzero_window_gives_the_full_frame_blur():
    rng = np.random.default_rng(0)
    frame = np.zeros((40, 50), np.uint8)
    frame[10:25, 30:48] = _u8(rng.random((15, 18)) < 0.6)
    win, (x0, y0, x1, y1) = masks.nonzero_window(frame, 2)
    bx, by, bw, bh = cv2.boundingRect(frame)
    assert (x0, y0, x1, y1) == (bx - 2, by - 2, min(50, bx + bw + 2), by + bh + 2)
    assert np.shares_memory(win, frame)  # inside the mask: a view
    full = cv2.medianBlur(frame, 5)
    assert not full[:y0].any() and not full[:, :x0].any() and not full[y1:].any()
    assert np.array_equal(masks.median_blur(win, 5), full[y0:y1, x0:x1])
    assert masks.nonzero_window(np.zeros((5, 5), np.uint8), 2) is None


def test_nonzero_window_of_a_box_pads_with_zeros():
    # a 4x6 mask that is the box at (x 10, y 20) of a 30x40 frame: the window reaches past it
    box = np.zeros((4, 6), np.uint8)
    box[1, 2] = box[2, 4] = 255
    win, (x0, y0, x1, y1) = masks.nonzero_window(box, 3, origin=(10, 20), frame_shape=(30, 40))
    assert (x0, y0, x1, y1) == (9, 18, 18, 26)
    frame = np.zeros((30, 40), np.uint8)
    frame[20:24, 10:16] = box
    assert win.shape == (8, 9) and np.array_equal(win, frame[y0:y1, x0:x1])


def test_grow_and_shrink_by_pixels():
    m = np.zeros((9, 9), bool)
    m[4, 4] = True
    g = masks.grow(m, 2)
    assert g.dtype == bool and g.sum() == 25 and g[2:7, 2:7].all()  # a 5x5 square
    assert np.array_equal(masks.shrink(g, 2), m)
    assert np.array_equal(masks.grow(g, -2), m)  # negative grows shrink
    assert masks.grow(m, 0) is m
    assert np.array_equal(masks.grow(_u8(m), 1), masks.grow(m, 1))  # u8 masks too
    edge = np.zeros((6, 6), bool)
    edge[:, :3] = True  # a hand cut by the frame's left edge keeps that edge
    assert np.array_equal(masks.shrink(edge, 1)[:, :2], np.ones((6, 2), bool))
    assert not masks.shrink(edge, 1)[:, 2].any()


def test_fill_holes():
    m = np.zeros((8, 10), bool)
    m[1:6, 1:6] = True
    m[3, 3] = False  # a hole
    m[0:3, 7:10] = True
    m[0, 9] = False  # a notch open to the border: not a hole
    got = masks.fill_holes(m)
    want = m.copy()
    want[3, 3] = True
    assert got.dtype == bool and np.array_equal(got, want)
    ring = np.ones((5, 5), bool)
    ring[2, 2] = False
    diag = ring.copy()
    diag[1, 1] = False  # joined to the hole only diagonally: still enclosed (4-connected background)
    assert masks.fill_holes(_u8(diag)).all()


def test_components_largest_first_with_min_area():
    m = np.zeros((10, 20), np.uint8)
    m[1:3, 1:3] = 255  # 4 px
    m[5:9, 10:16] = 255  # 24 px
    m[0, 19] = 255  # 1 px
    got = list(masks.components(m, min_area=2))
    assert [c.area for c in got] == [24, 4]
    big = got[0]
    assert big.box == (10, 5, 6, 4) and big.mask.shape == (4, 6) and big.mask.all()
    assert big.centroid == pytest.approx((12.5, 6.5))
    assert [c.area for c in masks.components(m)] == [24, 4, 1]


def test_largest_component_and_the_preferred_one():
    m = np.zeros((10, 20), np.uint8)
    m[1:3, 1:3] = 255
    m[5:9, 10:16] = 255
    (box, bm) = masks.largest_component(m)
    assert box == (10, 5, 6, 4) and bm.dtype == np.uint8 and (bm == 255).all()
    assert masks.largest_component(m, min_area=25) is None
    assert masks.largest_component(np.zeros((4, 4), np.uint8)) is None
    prefer = np.zeros(m.shape, bool)
    prefer[2, 2] = True  # the small blob was tracked: it wins
    assert masks.largest_component(m, prefer=prefer)[0] == (1, 1, 2, 2)
    diag = np.zeros((3, 3), np.uint8)
    diag[0, 0] = diag[1, 1] = 255  # 8-connected: one blob
    assert masks.largest_component(diag)[0] == (0, 0, 2, 2)


def _label_map():
    lab = np.zeros((8, 12), np.uint8)
    lab[1:4, 1:4] = LEFT
    lab[6, 1] = LEFT  # a stray left pixel
    lab[2:7, 7:11] = RIGHT
    lab[0, 11] = RIGHT
    return lab


def test_class_counts_and_swap():
    lab = _label_map()
    assert masks.class_counts(lab).tolist() == [96 - 10 - 21, 10, 21]
    sw = masks.swap_left_right(lab)
    assert sw.dtype == np.uint8 and sw.shape == lab.shape
    assert np.array_equal(sw == LEFT, lab == RIGHT) and np.array_equal(sw == RIGHT, lab == LEFT)
    assert np.array_equal(masks.swap_left_right(sw), lab)
    with pytest.raises(ValueError, match="value 3"):
        masks.class_counts(np.array([[0, 3]], np.uint8))


def test_keep_largest_per_class():
    lab = _label_map()
    got = masks.keep_largest_per_class(lab)
    want = lab.copy()
    want[6, 1] = want[0, 11] = BACKGROUND
    assert got.dtype == np.uint8 and np.array_equal(got, want)
    assert not masks.keep_largest_per_class(np.zeros((3, 3), np.uint8)).any()


def test_flood_fill_and_delete_blob():
    lab = _label_map()
    lab[2, 2] = BACKGROUND  # a hole in the left hand
    filled = masks.flood_fill(lab, 2, 2, LEFT)
    assert filled[2, 2] == LEFT and (filled != lab).sum() == 1
    assert lab[2, 2] == BACKGROUND  # the input is not written
    gone = masks.delete_blob(lab, 8, 3)
    assert not (gone[2:7, 7:11] == RIGHT).any() and gone[0, 11] == RIGHT
    assert np.array_equal(masks.delete_blob(lab, 0, 0), lab)  # on background: nothing changes
    diag = np.zeros((3, 3), np.uint8)
    diag[0, 0] = diag[1, 1] = RIGHT
    assert not masks.delete_blob(diag, 0, 0).any()  # 8-connected
    assert masks.flood_fill(diag, 0, 0, LEFT, connectivity=4).tolist() == [[1, 0, 0], [0, 2, 0], [0, 0, 0]]
    with pytest.raises(ValueError, match="outside"):
        masks.flood_fill(lab, 12, 0, LEFT)


def test_grow_and_shrink_a_class():
    lab = np.zeros((7, 9), np.uint8)
    lab[3, 3] = LEFT
    lab[3, 5] = RIGHT
    grown = masks.grow_class(lab, LEFT, 2)
    assert grown[3, 5] == RIGHT  # the other hand is not taken
    assert (grown == LEFT).sum() == 24 and grown[1:6, 1:6][grown[1:6, 1:6] != RIGHT].tolist() == [LEFT] * 24
    shrunk = masks.shrink_class(grown, LEFT, 1)
    assert shrunk.dtype == np.uint8 and shrunk[3, 5] == RIGHT
    # a LEFT pixel survives where its 3x3 neighbourhood is all LEFT: the RIGHT pixel takes 3
    assert (shrunk == LEFT).sum() == 9 - 3 and (shrunk[3, 3] == LEFT)


def test_brush_paints_discs_and_bands():
    lab = np.zeros((20, 30), np.uint8)
    dot = masks.brush(lab, [(10, 10)], 3, RIGHT)
    want = np.zeros_like(lab)
    cv2.circle(want, (10, 10), 3, RIGHT, -1)
    assert np.array_equal(dot, want) and not lab.any()
    stroke = masks.brush(lab, [(5, 5), (20, 5)], 2, LEFT)
    assert (stroke[3:8, 5:21] == LEFT).all() and set(np.unique(stroke)) == {0, LEFT}
    erase = masks.brush(stroke, [(12, 5)], 1, BACKGROUND)
    assert erase[5, 12] == BACKGROUND and erase[5, 5] == LEFT


def test_grow_and_shrink_equal_square_kernel_morphology():
    # what the GrabCut refinement relied on: a 5x5 erosion twice is a shrink by 4 px, a 5x5
    # dilation a grow by 2 px (and the colour proposal's blob rim: a (2r+1)-square kernel)
    rng = np.random.default_rng(7)
    k = np.ones((5, 5), np.uint8)
    for _ in range(20):
        h, w = (int(v) for v in rng.integers(1, 40, 2))
        c = (rng.random((h, w)) < 0.7).astype(np.uint8)
        assert np.array_equal(masks.shrink(c, 4), cv2.erode(c, k, iterations=2) > 0)
        assert np.array_equal(masks.grow(c, 2), cv2.dilate(c, k) > 0)
        assert np.array_equal(masks.grow(c > 0, 3), cv2.dilate(c, np.ones((7, 7), np.uint8)) > 0)


# --- the reviewer's edits ------------------------------------------------------------------

def _two_hands():
    lab = np.zeros((40, 60), np.uint8)
    lab[10:30, 5:25] = masks.LEFT
    lab[10:30, 35:55] = masks.RIGHT
    return lab


def test_stroke_mask_joins_far_apart_points_without_gaps():
    m = masks.stroke_mask((40, 60), [(2, 20), (57, 20)], 1)
    assert m[19:22, 2:58].all() and not m[17].any() and m.dtype == bool
    assert not masks.stroke_mask((40, 60), [], 3).any()


def test_brush_stroke_keeps_the_other_hand_unless_told():
    lab = _two_hands()
    out = masks.brush_stroke(lab, [(0, 20), (59, 20)], 2, masks.LEFT)
    assert (out[20, 25:35] == masks.LEFT).all() and (out[20, 35:55] == masks.RIGHT).all()
    assert (out[18:23, 55:60] == masks.LEFT).all() and np.array_equal(lab, _two_hands())
    over = masks.brush_stroke(lab, [(0, 20), (59, 20)], 2, masks.LEFT, overwrite_other_hand=True)
    assert (over[20, :] == masks.LEFT).all()
    bg = masks.brush_stroke(lab, [(0, 20), (59, 20)], 2, masks.BACKGROUND)
    assert (bg[20, :] == 0).all()


def test_erase_stroke_erases_one_class_or_all():
    lab = _two_hands()
    out = masks.erase_stroke(lab, [(0, 20), (59, 20)], 1, masks.RIGHT)
    assert (out[20, 5:25] == masks.LEFT).all() and (out[19:22, 35:55] == 0).all()
    assert (masks.erase_stroke(lab, [(0, 20), (59, 20)], 1)[19:22] == 0).all()


def test_paint_mask_and_count_holes():
    lab = _two_hands()
    sel = np.zeros(lab.shape, bool)
    sel[:, 20:40] = True
    out = masks.paint_mask(lab, sel, masks.LEFT, keep=(masks.RIGHT,))
    assert (out[:, 20:35] == masks.LEFT).all() and (out[10:30, 35:40] == masks.RIGHT).all()
    ring = np.zeros((20, 20), bool)
    ring[2:18, 2:18] = True
    ring[5:8, 5:8] = False
    ring[10:14, 10:14] = False
    assert masks.count_holes(ring) == 2 and masks.count_holes(ring, min_area=10) == 1
    assert masks.count_holes(np.zeros((5, 5), bool)) == 0


def test_carry_edit_applies_added_and_cleared_pixels_at_similar_depth():
    before = _two_hands()
    after = before.copy()
    after[0:5, 0:10] = masks.LEFT  # added
    after[10:15, 5:25] = masks.BACKGROUND  # cleared from the left hand
    target = np.roll(before, 1, axis=1)  # the hands moved one pixel
    out = masks.carry_edit(before, after, target)
    assert (out[0:5, 0:10] == masks.LEFT).all()
    assert (out[10:15, 6:25] == 0).all() and out[12, 25] == masks.LEFT  # only where the target still had it
    d_src = np.full(before.shape, 0.5, np.float32)
    d_dst = d_src.copy()
    d_dst[0:5, 0:5] = 0.9  # something else there now
    d_dst[0, 9] = np.nan
    out = masks.carry_edit(before, after, target, d_src, d_dst, tol_m=0.05)
    assert (out[0:5, 0:5] == 0).all() and (out[0:5, 5:9] == masks.LEFT).all() and out[0, 9] == 0
