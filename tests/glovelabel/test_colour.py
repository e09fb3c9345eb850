import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from glovelabel.colour import (ColourModel, HSVRange, circular_mean_hue, grabcut_rect, parse_rect, propose_model,
                               seed_from_rectangles)
from glovelabel.errors import ConfigError, InputError

_spec = importlib.util.spec_from_file_location("c2_blobs", Path(__file__).parent / "ingest" / "blobs.py")
blobs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blobs)

cv2.setNumThreads(1)


def _hsv_image(hues, s=200, v=150):
    hsv = np.zeros((1, len(hues), 3), np.uint8)
    hsv[0, :, 0] = hues
    hsv[0, :, 1] = s
    hsv[0, :, 2] = v
    return hsv


def test_wrapped_range_masks_through_red():
    r = HSVRange(170, 8, 100, 255, 50, 255)
    assert r.wraps
    m = r.mask(_hsv_image([169, 170, 179, 0, 8, 9, 90]))
    assert m.tolist() == [[False, True, True, True, True, False, False]]
    assert r.hue_centre == pytest.approx(179.0)


def test_plain_range_and_sv_bounds():
    r = HSVRange(50, 70, 100, 220, 50, 200)
    hsv = np.array([[[60, 200, 150], [60, 90, 150], [60, 200, 210], [71, 200, 150]]], np.uint8)
    assert r.mask(hsv).tolist() == [[True, False, False, False]]


def test_range_rejects_bad_values():
    with pytest.raises(ConfigError):
        HSVRange(0, 180, 0, 255, 0, 255)
    with pytest.raises(ConfigError):
        HSVRange(0, 10, 200, 100, 0, 255)


def test_circular_statistics_give_wrapped_range_for_red_pixels():
    rng = np.random.default_rng(0)
    hues = rng.choice([176, 177, 178, 179, 0, 1, 2, 3, 4], 2000)
    px = np.stack([hues, np.full(2000, 200), np.full(2000, 150)], 1).astype(np.uint8)
    mean = circular_mean_hue(px[:, 0])
    assert min(mean, 180 - mean) < 1.0, mean
    r = HSVRange.from_pixels(px, hue_margin=2)
    assert r.wraps, r
    # the range spans ~ 174..6, not the whole circle
    assert (r.h_hi - r.h_lo) % 180 < 20
    assert r.mask(_hsv_image([176, 0, 4])).all()
    assert not r.mask(_hsv_image([90, 150])).any()


def test_colour_model_with_chroma_ranges_round_trips_and_old_files_load(tmp_path):
    box, chroma = HSVRange(50, 70, 120, 250, 90, 230), HSVRange(52, 68, 100, 240, 45, 255)
    m = ColourModel(box, HSVRange(170, 8, 100, 255, 80, 255), {"method": "manual"}, (chroma, chroma))
    m.save(tmp_path / "m.json")
    back = ColourModel.load(tmp_path / "m.json")
    assert back.chroma == (chroma, chroma) and back.swapped().chroma == (chroma, chroma)
    d = m.to_dict()
    del d["chroma"]  # a model file written before the chroma model
    assert ColourModel.from_dict(d).chroma is None


def test_colour_model_json_round_trip(tmp_path):
    m = ColourModel(HSVRange(55, 65, 150, 255, 80, 255), HSVRange(172, 6, 120, 255, 60, 255),
                    {"method": "grabcut-rect", "seed_frames": [0, 5], "rectangles": {"left": [[1, 2, 30, 40]]}})
    p = tmp_path / "m.json"
    m.save(p)
    back = ColourModel.load(p)
    assert back == m
    assert back.provenance == m.provenance
    assert back.right.wraps
    sw = back.swapped()
    assert sw.left == m.right and sw.right == m.left and sw.provenance["swapped"] is True


def test_colour_model_bad_files(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match="bad.json: colour model is not valid JSON"):
        ColourModel.load(p)
    p.write_text('{"schema": "glovelabel.colour_model", "schema_version": 1, "left": {"h_lo": 1}}')
    with pytest.raises(InputError, match="bad colour model"):
        ColourModel.load(p)
    with pytest.raises(InputError, match="not found"):
        ColourModel.load(tmp_path / "missing.json")


def test_parse_rect():
    assert parse_rect("10,20,30,40") == (10, 20, 30, 40)
    with pytest.raises(ConfigError, match="--left"):
        parse_rect("10,20,30", "--left")
    with pytest.raises(ConfigError):
        parse_rect("10,20,2,40")


def test_grabcut_recovers_blob():
    rgb, depth, labels = blobs.scene()
    truth = labels == 1
    full = grabcut_rect(rgb, blobs.rect_of(labels, 1, pad=15), max_side=1000)
    assert (full & truth).sum() / (full | truth).sum() > 0.97
    # downscaled GrabCut drops the blocky boundary: nearly no background, most of the glove
    fast = grabcut_rect(rgb, blobs.rect_of(labels, 1, pad=15), max_side=100)
    assert (fast & truth).sum() > 0.99 * fast.sum()
    assert (fast & truth).sum() > 0.75 * truth.sum()


def test_seeding_recovers_glove_colours():
    rgb, depth, labels = blobs.scene()
    m = seed_from_rectangles([rgb], [blobs.rect_of(labels, 1, 15)], [blobs.rect_of(labels, 2, 15)], [depth],
                             provenance={"recording": "x"})
    assert m.left.h_lo <= 60 <= m.left.h_hi and not m.left.wraps
    assert m.right.wraps  # red glove straddles 179/0
    assert m.right.mask(_hsv_image([0, 178], s=210, v=180)).all()
    assert m.provenance["method"] == "grabcut-rect" and m.provenance["recording"] == "x"
    # the ranges exclude the grey background and each other's glove
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    assert (m.left.mask(hsv) & (labels == 1)).sum() > 0.95 * (labels == 1).sum()
    assert (m.left.mask(hsv) & (labels != 1)).sum() < 0.01 * (labels == 1).sum()


def test_auto_proposal_finds_two_gloves_left_on_image_right():
    frames = [blobs.scene(seed=s, shift=2 * s) for s in range(3)]
    m = propose_model([f[0] for f in frames], [f[1] for f in frames])
    assert m.provenance["method"] == "auto"
    assert abs(m.provenance["hues"]["left"] - 60) < 4  # green blob is on the image's right
    hsv = cv2.cvtColor(frames[0][0], cv2.COLOR_RGB2HSV)
    lab = frames[0][2]
    assert (m.left.mask(hsv) & (lab == 1)).sum() > 0.95 * (lab == 1).sum()
    assert (m.right.mask(hsv) & (lab == 2)).sum() > 0.95 * (lab == 2).sum()
    swapped = propose_model([f[0] for f in frames], [f[1] for f in frames], swap=True)
    assert swapped.left == m.right
    by_hue = propose_model([f[0] for f in frames], [f[1] for f in frames], left_hue=175)
    assert by_hue.left == m.right


def test_auto_proposal_fails_clearly_on_one_colour_scene():
    rgb, depth, _ = blobs.scene(right_hsv=blobs.GREEN)
    with pytest.raises(InputError, match=r"rec.mov: cannot find two distinct glove colours.*hue 60"):
        propose_model([rgb], [depth], source="rec.mov")


def test_auto_proposal_ignores_gloves_without_valid_depth():
    rgb, depth, labels = blobs.scene()
    depth[labels == 2] = np.nan
    with pytest.raises(InputError, match="two distinct"):
        propose_model([rgb], [depth])


def test_left_right_decided_over_frames_not_by_the_first():
    # hands crossed in the first frame only: the green glove is on the image's right later
    crossed = blobs.scene(left_hsv=blobs.RED, right_hsv=blobs.GREEN, seed=9)
    frames = [crossed] + [blobs.scene(seed=s, shift=3 * s) for s in range(1, 4)]
    m = propose_model([f[0] for f in frames], [f[1] for f in frames])
    assert abs(m.provenance["hues"]["left"] - 60) < 4
    assert "mean over the proposal frames" in m.provenance["left_right_rule"]


LOOKALIKE_BOX = (60, 262, 200, 58)  # x, y, w, h pixels: below the gloves of a 320x320 blob scene


def _with_lookalike(frame, hsv=(65, 212, 200), box=LOOKALIKE_BOX, seed=0):
    """A blob scene plus a static look-alike box (by default the LEFT glove's hue + 5, more
    saturated and brighter: HSV 65/212/200 against 60/200/190; larger than a glove), in
    the depth range; noise as the gloves'."""
    rgb, depth, labels = (a.copy() for a in frame)
    x, y, w, h = box
    rng = np.random.default_rng(seed)
    patch = np.zeros((h, w, 3), np.int16)
    patch[...] = hsv
    patch[..., 0] += rng.integers(-3, 4, (h, w)).astype(np.int16)
    patch[..., 1:] += rng.normal(0, 6, (h, w, 2)).astype(np.int16)
    rgb[y:y + h, x:x + w] = cv2.cvtColor(np.clip(patch, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)
    depth[y:y + h, x:x + w] = 0.9
    return rgb, depth, labels


def test_narrow_against_cuts_a_lookalike_keeps_the_glove():
    from glovelabel.colour import narrow_against

    rng = np.random.default_rng(0)

    def pixels(h, s, v, n):
        return np.stack([rng.normal(h, 2, n).round() % 180, rng.normal(s, 10, n).clip(0, 255).round(),
                         rng.normal(v, 30, n).clip(0, 255).round()], 1).astype(np.uint8)

    pos, neg = pixels(60, 190, 180, 5000), pixels(67, 232, 200, 6000)
    r = HSVRange(52, 72, 150, 250, 60, 255)
    n = narrow_against(r, pos, neg)
    inside = lambda rr, px: rr.mask(px[None])[0].mean()  # noqa: E731
    assert inside(n, pos) >= 0.85 and inside(n, neg) < 0.2 < inside(r, neg)
    assert r.h_lo <= n.h_lo <= n.h_hi <= r.h_hi and n.s_hi <= r.s_hi  # never wider
    assert narrow_against(r, pos, neg[:0]) == r  # nothing to cut against
    # negatives of the glove's own colour (another piece of it): cutting would not pay
    assert narrow_against(r, pos, pixels(60, 190, 180, 1000)) == r


def test_rectangle_seeding_narrows_against_a_static_lookalike():
    from glovelabel.label import LabelParams, label_frame

    rgb, depth, labels = _with_lookalike(blobs.scene(h=320))
    m = seed_from_rectangles([rgb], [blobs.rect_of(labels, 1, 15)], [blobs.rect_of(labels, 2, 15)], [depth])
    assert m.provenance["narrowed_against_lookalikes"] == ["left"]
    # a later frame: the glove half hidden, so the box is the larger blob of its colour
    later = _with_lookalike(blobs.scene(h=320, shift=-10, seed=5), seed=5)
    later[0][:, 214:] = later[0][0, 0]
    lab = label_frame(later[0], later[1], m, LabelParams())
    x, y, w, h = LOOKALIKE_BOX
    assert np.count_nonzero(lab[y:y + h, x:x + w] == 1) < 0.05 * w * h
    assert np.count_nonzero((lab == 1) & (later[2] == 1)) > 0.5 * np.count_nonzero(later[2][:, :214] == 1)


def test_auto_proposal_prefers_the_moving_glove_to_a_static_lookalike():
    # the look-alike box is far more saturated and brighter than the green glove (chroma 1.5x,
    # a higher score by chroma alone) and 6 hue units from it; the gloves move, the box does not
    frames = [_with_lookalike(blobs.scene(seed=s, shift=12 * s - 30, h=320), (66, 240, 245), seed=s)
              for s in range(6)]
    for left_hue in (None, 60):
        m = propose_model([f[0] for f in frames], [f[1] for f in frames], left_hue=left_hue)
        # the two hues are one peak of the smoothed histogram; its blob is the glove's
        assert abs(m.provenance["hues"]["left"] - 62) < 4 and abs(m.provenance["hues"]["right"] - 1) < 4
        rgb, _, lab = frames[0]
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        left = m.chroma[0]  # what the default labelling tests
        assert (left.mask(hsv) & (lab == 1)).sum() > 0.85 * (lab == 1).sum()
        x, y, w, h = LOOKALIKE_BOX
        assert left.mask(hsv)[y:y + h, x:x + w].mean() < 0.1
