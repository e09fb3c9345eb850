"""The picture: fitting, zoom and pan, the views, tint and outline, the half-block cells."""

import numpy as np
from review_helpers import frame

from glovelabel.review.render import TINT, ViewOptions, compose, viewport
from glovelabel.review.widgets.cells import HALF, canvas_strips


def test_viewport_fits_keeps_aspect_and_maps_back():
    vp = viewport(128, 96, 200, 100)
    assert (vp.cw, vp.ch) == (133, 100) and vp.ox == 33 and vp.oy == 0
    assert vp.to_image(vp.ox, 0) == (0, 0) and vp.to_image(vp.ox + vp.cw - 1, 99) == (127, 95)
    assert vp.to_image(0, 0) is None
    z = viewport(128, 96, 200, 100, zoom=4, centre=(120, 90))  # clamped inside the image
    assert (z.x0, z.y0, z.w, z.h) == (96.0, 72.0, 32.0, 24.0)


def test_views_tint_outline_and_compare():
    depth, labels, rgb = frame(0)
    c, vp = compose(rgb, depth, labels, ViewOptions(opacity=1.0), 128, 96)
    assert tuple(c[48, 30]) == TINT[1] and tuple(c[48, 90]) == TINT[2] and tuple(c[5, 5]) == (120, 120, 120)
    c, _ = compose(rgb, depth, labels, ViewOptions(outline=True), 128, 96)
    assert tuple(c[48, 30]) != TINT[1] and tuple(c[48, 16]) == TINT[1]  # inside untouched, the edge drawn
    c, _ = compose(rgb, depth, labels, ViewOptions(view="labels"), 128, 96)
    assert tuple(c[5, 5]) == (0, 0, 0) and tuple(c[48, 30]) == TINT[1]
    c, _ = compose(rgb, lambda: depth, labels, ViewOptions(view="depth", opacity=0), 128, 96)
    assert c[5, 5].tolist() != c[48, 30].tolist()  # table (0.9 m) and hand (0.5 m) differ
    auto = np.zeros_like(labels)
    c, vp = compose(rgb, depth, labels, ViewOptions(view="compare", opacity=1.0), 256, 96, auto=auto)
    assert vp.ox >= 128 and tuple(c[48, vp.ox + 30]) == TINT[1] and tuple(c[48, 30]) != TINT[1]
    z, _ = compose(rgb, depth, labels, ViewOptions(zoom=8, centre=(30, 48), opacity=1.0), 128, 96)
    assert (z == np.array(TINT[1], np.uint8)).all(-1).mean() > 0.9  # zoomed into the left hand


def test_half_block_cells_two_pixels_each():
    canvas = np.zeros((4, 3, 3), np.uint8)
    canvas[0] = (255, 0, 0)
    canvas[1] = (0, 0, 252)
    canvas[2:, 2] = (0, 255, 0)
    strips = canvas_strips(canvas)
    assert len(strips) == 2 and all(s.cell_length == 3 for s in strips)
    seg = list(strips[0])[0]
    assert seg.text == HALF * 3  # a run of equal cells is one segment
    assert seg.style.color.triplet == (252, 0, 0) and seg.style.bgcolor.triplet == (0, 0, 252)  # 6-bit rounding
    assert len(list(strips[1])) == 2
