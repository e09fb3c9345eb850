import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from glovelabel.colour import ColourModel
from glovelabel.errors import InputError
from glovelabel.ingest import IngestOptions, SeedSpec, ingest
from glovelabel.label import LabelParams, confusion, f1_scores
from glovelabel.shards import Status, open_shard, validate_shard

_spec = importlib.util.spec_from_file_location("c2_blobs", Path(__file__).parent / "ingest" / "blobs.py")
blobs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blobs)

cv2.setNumThreads(1)
N = 24


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    path = d / "gloves.mov"
    gts = blobs.write_recording(path, N)
    return path, gts


def _read_all(out_dir: Path, rid: str = "gloves"):
    shards = sorted(out_dir.glob(f"{rid}-*.h5"))
    idx, labs, deps, st = [], [], [], []
    for p in shards:
        with open_shard(p) as sh:
            idx.append(sh.source_index)
            st.append(sh.status)
            labs += [sh.labels(i) for i in range(len(sh))]
            deps += [sh.depth_raw(i) for i in range(len(sh))]
    return shards, np.concatenate(idx), np.stack(labs), np.stack(deps), np.concatenate(st)


def test_ingest_end_to_end_auto_seeded(rec, tmp_path):
    path, gts = rec
    out = tmp_path / "out"
    res = ingest(path, IngestOptions(out_dir=str(out), shard_frames=10, subject_id="s01"), progress=False)
    assert res.n_frames == N and res.n_written == N and len(res.shards) == 3
    shards, idx, labs, deps, st = _read_all(out)
    assert [p.name for p in shards] == ["gloves-00000.h5", "gloves-00001.h5", "gloves-00002.h5"]
    for p in shards:
        assert validate_shard(p) == []
    assert idx.tolist() == list(range(N))
    assert (st == int(Status.UNREVIEWED)).all()
    f1 = f1_scores(confusion(labs, gts))
    assert f1[1] > 0.95 and f1[2] > 0.95, f1
    assert deps.dtype == np.uint16 and set(np.unique(deps)) <= {600, 1200}
    with open_shard(shards[1]) as sh:
        assert sh.meta.subject_id == "s01" and sh.meta.segment_index == 1
        assert sh.meta.colour_model["provenance"]["method"] == "auto"
        assert sh.meta.params["label"]["median_ksize"] == 5
    model = ColourModel.load(out / "gloves.colour.json")
    assert abs(model.provenance["hues"]["left"] - 60) < 4  # green blob is on the image's right
    record = json.loads((out / "gloves.ingest.json").read_text())
    assert record["complete"] and record["n_frames"] == N
    # the hash runs beside the frame loop; every shard and the run record still carry it
    from glovelabel.ingest import source_sha256

    sha = source_sha256(path)
    assert record["source_sha256"] == sha
    for p in shards:
        with open_shard(p) as sh:
            assert sh.meta.source_sha256 == sha


def test_rectangle_seeding_and_rerun_is_a_no_op(rec, tmp_path):
    path, gts = rec
    out = tmp_path / "out"
    seed = SeedSpec(left_rect=blobs.rect_of(gts[0], 1, 12), right_rect=blobs.rect_of(gts[0], 2, 12))
    opts = IngestOptions(out_dir=str(out), shard_frames=100, threads=False)
    res = ingest(path, opts, seed, progress=False)
    assert res.model.provenance["method"] == "grabcut-rect"
    _, _, labs, _, _ = _read_all(out)
    f1 = f1_scores(confusion(labs, gts))
    assert f1[1] > 0.95 and f1[2] > 0.95, f1
    mtime = res.shards[0].stat().st_mtime_ns
    again = ingest(path, opts, seed, progress=False)
    assert again.already_complete and again.shards[0].stat().st_mtime_ns == mtime
    # other parameters: refused without --force, then replaced with it
    other = IngestOptions(out_dir=str(out), shard_frames=100, label=LabelParams(median_ksize=3))
    with pytest.raises(InputError, match=r"gloves-00000.h5: existing shard was made from other parameters; pass --force"):
        ingest(path, other, seed, progress=False)
    forced = ingest(path, IngestOptions(out_dir=str(out), shard_frames=100, label=LabelParams(median_ksize=3),
                                        force=True), seed, progress=False)
    with open_shard(forced.shards[0]) as sh:
        assert sh.meta.params["label"]["median_ksize"] == 3


def test_start_end_every(rec, tmp_path):
    path, _ = rec
    res = ingest(path, IngestOptions(out_dir=str(tmp_path), start=3, end=20, every=2, shard_frames=4),
                 progress=False)
    shards, idx, _, _, _ = _read_all(tmp_path)
    assert idx.tolist() == list(range(3, 20, 2))
    assert len(shards) == 3 and res.n_frames == 9
    with open_shard(shards[1]) as sh:
        assert sh.source_index.tolist() == [11, 13, 15, 17]


class _Kill(Exception):
    pass


def test_resume_after_interruption_matches_uninterrupted_run(rec, tmp_path):
    path, _ = rec
    opts = lambda d: IngestOptions(out_dir=str(d), shard_frames=7, label=LabelParams(temporal=True))  # noqa: E731
    ingest(path, opts(tmp_path / "ref"), progress=False)

    def kill_after(k):
        def cb(n, _idx):
            if n == k:
                raise _Kill
        return cb

    out = tmp_path / "run"
    with pytest.raises(_Kill):
        ingest(path, opts(out), progress=False, on_frame=kill_after(17))
    # shards 0 and 1 (frames 0..13) are complete, shard 2 was being written: no file looks complete,
    # and the run record says the run is unfinished
    assert sorted(p.name for p in out.iterdir()) == ["gloves-00000.h5", "gloves-00001.h5", "gloves.ingest.json"]
    assert json.loads((out / "gloves.ingest.json").read_text())["complete"] is False
    res = ingest(path, opts(out), progress=False)
    assert res.n_resumed_shards == 2 and res.n_written == N - 14 and res.n_frames == N
    ref, run = _read_all(tmp_path / "ref"), _read_all(out)
    assert [p.name for p in ref[0]] == [p.name for p in run[0]]
    for a, b in zip(ref[1:], run[1:], strict=True):
        np.testing.assert_array_equal(a, b)
    # killed after the last shard but before the run record: the rerun only writes the record
    (out / "gloves.ingest.json").unlink()
    again = ingest(path, opts(out), progress=False)
    assert again.n_written == 0 and again.n_resumed_shards == 4 and (out / "gloves.ingest.json").exists()


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "glovelabel.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd)


def _assert_one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_bad_inputs_exit_2_and_leave_nothing(tmp_path):
    out = tmp_path / "o"
    r = _cli("ingest", tmp_path / "missing.mov", "-o", out)
    _assert_one_line_error(r, "missing.mov", "no such file")
    empty = tmp_path / "empty.mov"
    empty.write_bytes(b"")
    _assert_one_line_error(_cli("ingest", empty, "-o", out), "empty.mov")
    text = tmp_path / "notes.mov"
    text.write_text("this is not a video\n" * 50)
    _assert_one_line_error(_cli("ingest", text, "-o", out), "notes.mov")
    nodepth = tmp_path / "nodepth.mov"
    blobs.write_recording(nodepth, 3, depth_fn=lambda i, d: np.full_like(d, np.nan))
    _assert_one_line_error(_cli("ingest", nodepth, "-o", out), "nodepth.mov", "depth")
    colour_only = tmp_path / "colour.mov"
    blobs.write_colour_only(colour_only)
    _assert_one_line_error(_cli("ingest", colour_only, "-o", out), "colour.mov", "depth")
    r3d = tmp_path / "cut.r3d"
    blobs.write_r3d(r3d)
    r3d.write_bytes(r3d.read_bytes()[: r3d.stat().st_size // 2])
    _assert_one_line_error(_cli("ingest", r3d, "-o", out), "cut.r3d")
    assert not out.exists()


@pytest.mark.parametrize("depth_size", [(320, 200), (320, 240)])
def test_colour_depth_size_mismatch_is_one_line_error_and_no_shard(tmp_path, depth_size):
    """Colour 640x480 with depth 320x200 (not a scale of it) or 320x240 (a scale, but nothing says
    it is aligned): refused before anything is written, naming the depth file."""
    folder = tmp_path / "take"
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir()
    rgb, depth, _ = blobs.scene(480, 640)
    dw, dh = depth_size
    raw = cv2.resize((np.nan_to_num(depth) * 1000).astype(np.uint16), (dw, dh), interpolation=cv2.INTER_NEAREST)
    for k in range(3):
        cv2.imwrite(str(folder / "color" / f"{k:05d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(folder / "depth" / f"{k:05d}.png"), raw)
    out = tmp_path / "o"
    r = _cli("ingest", folder, "-o", out, "--intrinsics", "500,500,320,240", "--no-progress")
    _assert_one_line_error(r, "00000.png", f"depth is {dw}x{dh} but colour is 640x480")
    assert not out.exists()


def test_r3d_ingest(tmp_path):
    r3d = tmp_path / "take.r3d"
    blobs.write_r3d(r3d, n=4)
    res = ingest(r3d, IngestOptions(out_dir=str(tmp_path / "o")), progress=False)
    assert res.n_frames == 4
    with open_shard(res.shards[0]) as sh:
        lab = sh.labels(0)
        assert sh.meta.intrinsics.width == lab.shape[1]
        assert (lab == 1).sum() > 500 and (lab == 2).sum() > 500  # both gloves labelled on the r3d grid


def test_r3d_colour_is_stored_as_the_recordings_own_jpeg(tmp_path):
    # the .r3d colour is kept on its grid, so its JPEG goes into the shard unchanged (no second
    # generation of JPEG loss, no encoding); with registration "depth" it is resampled and encoded
    import zipfile

    import h5py

    from glovelabel.readers import open_recording

    r3d = tmp_path / "take.r3d"
    blobs.write_r3d(r3d, n=3)
    res = ingest(r3d, IngestOptions(out_dir=str(tmp_path / "o")), progress=False)
    with open_recording(r3d) as r:
        colours = [fr.color for fr in r.frames()]
    with zipfile.ZipFile(r3d) as z, open_shard(res.shards[0]) as sh, h5py.File(res.shards[0]) as f:
        assert f["color"].attrs["n_source_jpeg"] == 3
        for i in range(3):
            assert f["color"][i].tobytes() == z.read(f"rgbd/{i}.jpg")
            np.testing.assert_array_equal(sh.color(i), colours[i])
    with open_recording(r3d, registration="depth") as r:
        fr = next(iter(r.frames()))
        assert fr.color_jpeg is None and fr.color.shape[:2] == (120, 160)


def test_r3d_min_confidence_invalidates_low_confidence_depth(tmp_path):
    r3d = tmp_path / "take.r3d"
    blobs.write_r3d(r3d, n=3, low_conf_rows=60)  # the top half of the 160x120 depth grid is low
    keep = ingest(r3d, IngestOptions(out_dir=str(tmp_path / "all")), progress=False)
    drop = ingest(r3d, IngestOptions(out_dir=str(tmp_path / "conf"), min_confidence=1), progress=False)
    with open_shard(keep.shards[0]) as a, open_shard(drop.shards[0]) as b:
        da, db = a.depth_raw(0), b.depth_raw(0)
        assert (da[:120] > 0).mean() > 0.9 and (db[:120] == 0).all()  # colour grid: 2x the depth rows
        np.testing.assert_array_equal(da[120:], db[120:])
        assert (b.labels(0)[:120] == 0).all() and b.meta.params["min_confidence"] == 1
        assert "min_confidence" not in a.meta.params  # unset: shards of older versions still resume
    from glovelabel.errors import ConfigError

    with pytest.raises(ConfigError, match="--min-confidence must be 0, 1 or 2"):
        IngestOptions(min_confidence=3)


def test_cli_ingest_and_seed(rec, tmp_path):
    path, gts = rec
    x, y, w, h = blobs.rect_of(gts[0], 1, 12)
    model = tmp_path / "m.json"
    r = _cli("seed", path, "--left", f"{x},{y},{w},{h}", "--right", ",".join(map(str, blobs.rect_of(gts[0], 2, 12))),
             "--seed-frames", "0,5", "-o", model)
    assert r.returncode == 0, r.stderr
    m = ColourModel.load(model)
    assert m.provenance["seed_frames"] == [0, 5] and m.left.h_lo <= 60 <= m.left.h_hi
    r = _cli("ingest", path, "--model", model, "--end", 6, "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "undecodable packets skipped: 0" in r.stdout
    assert validate_shard(tmp_path / "gloves.shards" / "gloves-00000.h5") == []
    r = _cli("ingest", path, "--model", model, "--left", "1,1,9,9", "--right", "1,1,9,9")
    _assert_one_line_error(r, "--model")


def test_depth_to_raw_matches_the_reference_conversion():
    from glovelabel.camera import depth_to_uint16
    from glovelabel.ingest import depth_to_raw

    rng = np.random.default_rng(0)
    d = (rng.random((48, 64)) * 3).astype(np.float32)
    d[rng.random(d.shape) < 0.1] = np.nan
    d[0, :6] = [-1.0, np.inf, 0.0004, 0.0016, 65.535, 70.0]
    raw = depth_to_raw(d, 0.001)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, depth_to_uint16(d, 0.001))
    assert raw[0, :6].tolist() == [0, 0, 0, 2, 65535, 0]


@pytest.mark.slow
def test_ingest_synthetic_easy_scene_reaches_f1_095(tmp_path):
    """The real synthetic generator (hands, clutter, sensor noise): auto seeding, defaults."""
    import h5py

    from glovelabel.synth.recording import synthesize

    path = tmp_path / "easy.mov"
    synthesize(path, 30, seed=1, scene="easy", progress=False)
    with h5py.File(path.with_suffix(".gt.h5"), "r") as f:
        gt = f["labels"][:]
    res = ingest(path, IngestOptions(out_dir=str(tmp_path / "o")), progress=False)
    _, idx, labs, _, _ = _read_all(tmp_path / "o", "easy")
    assert idx.tolist() == list(range(30)) and res.n_frames == 30
    f1 = f1_scores(confusion(labs, gt[idx]))
    assert f1[1] >= 0.95 and f1[2] >= 0.95, f1


def test_swap_exchanges_left_and_right(rec, tmp_path):
    path, gts = rec
    opts = lambda d: IngestOptions(out_dir=str(tmp_path / d), end=8)  # noqa: E731
    ingest(path, opts("a"), progress=False)
    res = ingest(path, opts("b"), SeedSpec(swap=True), progress=False)
    assert "swapped by --swap" in res.model.provenance["left_right_rule"]
    a, b = _read_all(tmp_path / "a")[2], _read_all(tmp_path / "b")[2]
    swap = np.array([0, 2, 1], np.uint8)
    np.testing.assert_array_equal(swap[a], b)
    assert f1_scores(confusion(swap[b], gts[:8]))[1] > 0.95


def test_container_frames_carry_the_stream_depth_that_ingest_stores(rec, tmp_path):
    from glovelabel.camera import depth_from_uint16
    from glovelabel.readers import open_recording

    path, _ = rec
    with open_recording(path) as r:
        frames = list(r.frames(end=4))
    for fr in frames:
        assert fr.depth_raw is not None and fr.depth_raw.dtype == np.uint16 and fr.depth_unit_m == 0.001
        np.testing.assert_array_equal(depth_from_uint16(fr.depth_raw, fr.depth_unit_m), fr.depth)
    ingest(path, IngestOptions(out_dir=str(tmp_path / "o"), end=4), progress=False)
    _, idx, _, deps, _ = _read_all(tmp_path / "o")
    np.testing.assert_array_equal(deps, np.stack([fr.depth_raw for fr in frames]))


def test_ingest_labels_from_the_stream_integers_as_from_metres(rec, tmp_path):
    # ingest asks the container reader for depth_raw only (ReadOptions(depth_metres=False): no
    # full-frame conversion); the frames and the labels must be those of the metres path
    from glovelabel.ingest import read_options
    from glovelabel.label import Labeller
    from glovelabel.readers import ReadOptions, open_recording

    assert not read_options(IngestOptions()).depth_metres
    path, _ = rec
    with open_recording(path) as r:
        full = list(r.frames(end=6))
    with open_recording(path) as r:
        lean = list(r.frames(end=6, options=ReadOptions(depth_metres=False)))
    res = ingest(path, IngestOptions(out_dir=str(tmp_path / "o"), end=6), progress=False)
    lab = Labeller(res.model)
    labels = _read_all(tmp_path / "o")[2]
    for a, b, stored in zip(full, lean, labels, strict=True):
        assert b.depth is None and b.shape == a.shape and np.array_equal(b.depth_raw, a.depth_raw)
        np.testing.assert_array_equal(b.depth_m(), a.depth)
        want = lab.label(a.color, a.depth)
        np.testing.assert_array_equal(lab.label(b.color, b.depth_raw, b.depth_unit_m), want)
        np.testing.assert_array_equal(stored, want)
    # (ingest labels with the chroma gate, from frames converted on its pool: same labels)
    assert np.asarray(labels).any()


def test_shards_in_another_depth_unit_than_the_stream(rec, tmp_path):
    # the stream holds millimetres; shards asked for 0.5 mm steps get the integers converted,
    # and the labels (made from the stream's integers) are those of the default run
    path, _ = rec
    ingest(path, IngestOptions(out_dir=str(tmp_path / "mm"), end=4), progress=False)
    ingest(path, IngestOptions(out_dir=str(tmp_path / "half"), end=4, depth_unit_m=0.0005), progress=False)
    _, _, lab_mm, dep_mm, _ = _read_all(tmp_path / "mm")
    _, _, lab_half, dep_half, _ = _read_all(tmp_path / "half")
    np.testing.assert_array_equal(lab_half, lab_mm)
    np.testing.assert_array_equal(dep_half, dep_mm.astype(np.uint32) * 2)


def test_review_jpeg_from_the_decoders_planes_matches_the_rgb(rec):
    from glovelabel.readers import open_recording
    from glovelabel.shards import decode_jpeg, encode_jpeg, encode_jpeg_i420

    path, _ = rec
    with open_recording(path) as r:
        fr = next(iter(r.frames(end=1)))
    assert fr.color_i420 is not None and fr.color_i420.shape == (fr.shape[0] * 3 // 2, fr.shape[1])
    planes = encode_jpeg_i420(fr.color_i420)
    assert planes is not None
    via_rgb = cv2.PSNR(decode_jpeg(encode_jpeg(fr.color)), fr.color)
    via_planes = cv2.PSNR(decode_jpeg(planes), fr.color)
    # same colours (video range expanded to JFIF's full range), no worse than through RGB
    assert via_planes > 38 and via_planes > via_rgb - 1.5, (via_planes, via_rgb)
    assert encode_jpeg_i420(fr.color_i420[:-1]) is None  # not an I420 layout: caller falls back


def test_parallel_labelling_workers_write_the_same_shards_as_one_thread(rec, tmp_path):
    # frames are labelled on a pool of threads but must reach the shard in source order,
    # with exactly the serial run's labels, depth and review JPEG
    path, _ = rec
    serial = ingest(path, IngestOptions(out_dir=str(tmp_path / "serial"), shard_frames=10, threads=False),
                    progress=False)
    pooled = ingest(path, IngestOptions(out_dir=str(tmp_path / "pooled"), shard_frames=10, workers=3),
                    progress=False)
    assert [p.name for p in serial.shards] == [p.name for p in pooled.shards]
    a, b = _read_all(tmp_path / "serial"), _read_all(tmp_path / "pooled")
    assert b[1].tolist() == list(range(N))
    for x, y in zip(a[1:], b[1:], strict=True):
        np.testing.assert_array_equal(x, y)
    for p, q in zip(serial.shards, pooled.shards, strict=True):
        with open_shard(p) as s1, open_shard(q) as s2:
            for i in range(len(s1)):
                np.testing.assert_array_equal(s1.color(i), s2.color(i))


def test_workers_option_is_validated():
    from glovelabel.errors import ConfigError
    from glovelabel.ingest import label_workers

    with pytest.raises(ConfigError, match="--workers must be >= 1"):
        IngestOptions(workers=0)
    assert label_workers(IngestOptions(workers=3)) == 3
    assert label_workers(IngestOptions(workers=3, label=LabelParams(temporal=True))) == 1
    assert 1 <= label_workers(IngestOptions()) <= 4


def test_pipelined_keeps_source_order_and_stops_on_errors():
    import random
    import threading
    import time

    from glovelabel.ingest import _pipelined

    rng = random.Random(0)

    def slow_square(x):
        time.sleep(rng.random() * 0.002)
        return x * x

    assert list(_pipelined(iter(range(50)), slow_square, workers=3)) == [x * x for x in range(50)]

    started = []
    lock = threading.Lock()

    def fails_at_5(x):
        with lock:
            started.append(x)
        if x == 5:
            raise ValueError("frame 5")
        return x

    with pytest.raises(ValueError, match="frame 5"):
        list(_pipelined(iter(range(1000)), fails_at_5, workers=2))
    assert max(started) < 5 + 16  # the source stops within the queue depth, the rest is never started

    gen = _pipelined(iter(range(1000)), lambda x: x, workers=2)
    assert next(gen) == 0
    gen.close()  # a consumer that stops early (an exception while writing) shuts the pool down
    assert not any(t.name.startswith("ingest-label") and t.is_alive() for t in threading.enumerate())


class _Keys:
    def __init__(self, keys):
        self.keys, self.asked = keys, []

    def keyframe_indices(self, start, end):
        self.asked.append((start, end))
        return None if self.keys is None else [k for k in self.keys if start <= k < end]


def test_proposal_prefers_keyframes_spread_over_the_first_10_s():
    from glovelabel.ingest import PROPOSAL_SPAN, proposal_indices

    step = PROPOSAL_SPAN // 8
    # no keyframe list (folders, intra-only colour): every step-th frame over the first 5 s
    assert proposal_indices(_Keys(None), 0, 8) == tuple(range(0, 8 * step, step))
    # a 1 s GOP at 30 fps: 10 keyframes in 10 s, 8 of them spread from the first to the last
    r = _Keys(range(0, 400, 30))
    assert proposal_indices(r, 0, 8) == (0, 30, 90, 120, 150, 180, 240, 270)
    assert r.asked == [(0, 2 * PROPOSAL_SPAN)]
    assert proposal_indices(_Keys(range(0, 400, 30)), 60, 3) == (60, 180, 330)
    assert proposal_indices(_Keys(range(0, 400, 30)), 0, 1) == (0,)
    # too few keyframes (a 2 s GOP): the regular sampling
    assert proposal_indices(_Keys(range(0, 400, 60)), 0, 8) == tuple(range(0, 8 * step, step))


def test_queue_depth_keeps_the_frames_in_flight_bounded():
    from glovelabel.ingest import queue_depth

    assert queue_depth(640, 480) == 16  # the measured choice at 640x480
    assert queue_depth(1280, 720) == 11
    assert queue_depth(3840, 2160) == 4 and queue_depth(8192, 8192) == 4  # never below 4
    assert queue_depth(1, 1) == 16
    assert queue_depth(1280, 720) * 1280 * 720 * 6.5 <= 64 << 20
