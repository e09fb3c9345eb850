"""Per-frame quality signals (glovelabel.quality): computed by the labeller, stored in the
shard, summarised, and turned into warnings that name the frames."""

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from glovelabel.camera import Intrinsics
from glovelabel.colour import ColourModel, HSVRange
from glovelabel.label import Labeller
from glovelabel.quality import COLUMNS, findings, quality_row, summary, warnings
from glovelabel.shards import ShardMeta, ShardWriter, open_shard, validate_shard

_spec = importlib.util.spec_from_file_location("q_blobs", Path(__file__).parent / "ingest" / "blobs.py")
blobs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blobs)

cv2.setNumThreads(1)
MODEL = ColourModel(HSVRange(52, 68, 120, 255, 100, 255), HSVRange(174, 7, 120, 255, 100, 255))
COL = {c: i for i, c in enumerate(COLUMNS)}


def test_labeller_quality_row_counts_what_it_labelled():
    rgb, depth, truth = blobs.scene()
    lab, q = Labeller(MODEL).label_with_quality(rgb, depth)
    assert q.dtype == np.float32 and q.shape == (len(COLUMNS),)
    assert q[COL["left_px"]] == np.count_nonzero(lab == 1) and q[COL["right_px"]] == np.count_nonzero(lab == 2)
    # one blob at one depth (a rim pixel or two off it), specks at most
    assert q[COL["left_depth_drop"]] < 0.01 and q[COL["left_rival"]] < 0.01
    ys, xs = np.nonzero(lab == 1)
    assert abs(q[COL["left_cx"]] - (xs.min() + xs.max() + 1) / 2) < 1e-3
    assert np.array_equal(Labeller(MODEL).label(rgb, depth), lab)


def test_quality_row_sees_a_rival_blob_and_depth_rejection():
    rgb, depth, truth = blobs.scene()
    # a green disc of a quarter of the glove's area elsewhere; half the glove pushed 0.3 m back
    cv2.circle(rgb, (30, 30), 20, blobs.hsv_to_rgb(blobs.GREEN), -1)
    ys, xs = np.nonzero(truth == 1)
    back = (truth == 1) & (np.arange(truth.shape[0])[:, None] > np.median(ys) + 10)
    depth[back] = 0.9
    _, q = Labeller(MODEL).label_with_quality(rgb, depth)
    disc = np.pi * 20 ** 2
    assert abs(q[COL["left_rival"]] - disc / np.count_nonzero(truth == 1)) < 0.1
    assert abs(q[COL["left_depth_drop"]] - back.sum() / (truth == 1).sum()) < 0.05
    assert q[COL["right_rival"]] == 0


def _table(n, px=5000.0):
    q = np.zeros((n, len(COLUMNS)), np.float32)
    rng = np.random.default_rng(0)
    for side in ("left", "right"):
        q[:, COL[f"{side}_px"]] = px * rng.uniform(0.9, 1.1, n)
        q[:, COL[f"{side}_cx"]] = 100 + 3 * np.arange(n)
        q[:, COL[f"{side}_cy"]] = 80 + rng.normal(0, 2, n)
    return q


def test_findings_name_a_lost_stretch_in_source_frames():
    q = _table(60)
    q[20:29, COL["left_px"]] = 0
    q[20:29, COL["left_cx"]] = np.nan
    q[40:42, COL["left_px"]] = 0  # two frames: not a stretch
    si = np.arange(60) * 2 + 100  # --every 2 from frame 100
    lines = warnings(q, si)
    assert lines == ["LEFT glove lost (no label): frames 140-156 (9 frames)"]
    assert warnings(_table(60), si) == []


def test_findings_flag_a_static_label_and_a_never_labelled_glove():
    q = _table(80)
    q[10:60, COL["right_cx"]] = 300.0  # the right label sits still for 50 frames
    q[10:60, COL["right_cy"]] = 200.0
    q[10:60, COL["right_px"]] = 4000.0
    q[:, COL["left_px"]] = 0
    f = {x.kind: x for x in findings(q, np.arange(80))}
    assert f["never"].side == "left"
    # the first still frame is the one after the label arrived there
    assert f["static"].side == "right" and f["static"].stretches == ((11, 59),)
    assert "static look-alike" in f["static"].message()
    s = summary(q, np.arange(80))
    assert s["left"]["frames_labelled"] == 0 and s["right"]["flagged"]["static"] == 49


def _meta(h=8, w=10):
    return ShardMeta("rec", "s", "rec.mov", "0" * 64, Intrinsics(10.0, 10.0, 5.0, 4.0, w, h))


def test_quality_is_stored_in_the_shard_and_old_shards_still_read(tmp_path):
    rows = _table(3)
    depth, lab = np.full((8, 10), 0.6, np.float32), np.zeros((8, 10), np.uint8)
    rgb = np.zeros((8, 10, 3), np.uint8)
    with ShardWriter(tmp_path / "q.h5", _meta()) as w:
        for i in range(3):
            w.append_encoded(w.encoder.encode(depth, lab, rgb, i, i / 30, quality=rows[i] if i != 1 else None))
    with ShardWriter(tmp_path / "old.h5", _meta()) as w:  # no rows: as shards before quality signals
        w.append(depth, lab, rgb, 0, 0.0)
    with open_shard(tmp_path / "q.h5") as sh:
        got = sh.quality()
    assert np.array_equal(got[[0, 2]], rows[[0, 2]]) and np.isnan(got[1]).all()
    with open_shard(tmp_path / "old.h5") as sh:
        assert sh.quality() is None
    assert validate_shard(tmp_path / "q.h5") == [] and validate_shard(tmp_path / "old.h5") == []


def test_ingest_warns_naming_the_frames_where_a_glove_is_lost(tmp_path):
    from glovelabel.ingest import IngestOptions, ingest
    from glovelabel.manifest import load_shards, shard_summary

    path = tmp_path / "gloves.mov"

    def away(i, depth):  # the LEFT glove (on the image's right) leaves R_D in frames 10-17
        if 10 <= i <= 17:
            depth[:, depth.shape[1] // 2:][depth[:, depth.shape[1] // 2:] < 1.0] = 2.0
        return depth

    blobs.write_recording(path, 24, depth_fn=away)
    model = tmp_path / "m.json"
    MODEL.save(model)
    from glovelabel.ingest import SeedSpec

    res = ingest(path, IngestOptions(out_dir=str(tmp_path / "out"), shard_frames=12), SeedSpec(model_file=str(model)),
                 progress=False)
    assert res.warnings == ("LEFT glove lost (no label): frames 10-17 (8 frames)",)
    record = json.loads((tmp_path / "out" / "gloves.ingest.json").read_text())
    assert record["quality_warnings"] == list(res.warnings)
    s = shard_summary(load_shards([tmp_path / "out"])[0])
    assert s["quality"]["left"]["frames_labelled"] == 10  # frames 0-9 of the first shard


@pytest.mark.parametrize("bad", [np.zeros((0, len(COLUMNS)))])
def test_empty_tables_find_nothing(bad):
    assert findings(bad, np.zeros(0, np.int64)) == []
    assert quality_row(np.zeros((4, 4), np.uint8), {}, {})[COL["left_px"]] == 0


def test_frame_flags_feed_the_reviewers_suspicion_queue():
    from glovelabel.quality import frame_flags
    from glovelabel.review.suspicion import HandStats, score_frames

    q = _table(80)
    q[10:60, COL["right_cx"]], q[10:60, COL["right_cy"]], q[10:60, COL["right_px"]] = 300.0, 200.0, 4000.0
    flags = frame_flags(q, np.arange(80))
    assert [i for i, f in enumerate(flags) if f] == list(range(11, 60))
    assert "static look-alike" in flags[30][0][1]
    hand = HandStats(4000, 300.0, 200.0, 1, 0, False, False)
    stats = [(hand, hand)] * 80
    plain, flagged = score_frames(stats, (480, 640)), score_frames(stats, (480, 640), flags)
    assert plain[30].score == 0 and flagged[30].score == 1.0 and "ingest quality" in flagged[30].explain()
    assert flagged[5].score == 0


def test_a_blob_at_the_edge_of_the_glove_hue_is_dropped_and_recorded():
    from glovelabel.label import LabelParams

    # the LEFT "glove" is an object of hue 67: inside the range 52..68, outside its centre 56..64
    rgb, depth, truth = blobs.scene(left_hsv=(67, 200, 190))
    lab, q = Labeller(MODEL, LabelParams(core_min=0.25)).label_with_quality(rgb, depth)
    assert not (lab == 1).any() and q[COL["left_px"]] == 0 and 0 < q[COL["left_core"]] < 0.25
    assert q[COL["right_core"]] > 0.9 and (lab == 2).any()
    # off by default (the column is then not computed)
    lab, q = Labeller(MODEL).label_with_quality(rgb, depth)
    assert (lab == 1).any() and np.isnan(q[COL["left_core"]])
    # the seeded box (§3.2) has no such check
    assert (Labeller(MODEL, LabelParams(colour="box")).label(rgb, depth) == 1).sum() > 0.5 * (truth == 1).sum()


def test_a_malformed_quality_dataset_is_one_clear_line(tmp_path):
    import h5py

    from glovelabel.errors import ShardError
    from glovelabel.quality import DATASET

    rows = _table(3)
    depth, lab = np.full((8, 10), 0.6, np.float32), np.zeros((8, 10), np.uint8)
    rgb = np.zeros((8, 10, 3), np.uint8)
    with ShardWriter(tmp_path / "q.h5", _meta()) as w:
        for i in range(3):
            w.append_encoded(w.encoder.encode(depth, lab, rgb, i, i / 30, quality=rows[i]))
    with h5py.File(tmp_path / "q.h5", "r+") as f:
        cols = f[DATASET].attrs["columns"]
        del f[DATASET]
        f.create_dataset(DATASET, data=np.zeros((2, len(COLUMNS)), np.float32))  # one row short
        f[DATASET].attrs["columns"] = cols
    with open_shard(tmp_path / "q.h5") as sh, pytest.raises(ShardError, match="malformed 'quality' dataset"):
        sh.quality()
