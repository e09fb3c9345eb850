"""Recording container + ground truth written by ``glovelabel synth`` (small 160x120 files)."""

from __future__ import annotations

import json
import subprocess
import sys

import av
import h5py
import numpy as np
import pytest

from glovelabel.errors import ConfigError, InputError
from glovelabel.synth.recording import encode_depth_mm, synthesize
from glovelabel.synth.scene import DEFAULT_INTRINSICS, SyntheticSequence

SMALL = DEFAULT_INTRINSICS.scaled(0.25)
N = 4


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "take.mov"
    summary = synthesize(out, N, 1, "easy", progress=False, intr=SMALL)
    frames = list(SyntheticSequence("easy", 1, N, SMALL))
    return out, summary, frames


def _decode(path, index):
    with av.open(str(path)) as c:
        s = c.streams.video[index]
        return [f.to_ndarray(format="rgb24") if index == 0 else f.to_ndarray() for f in c.decode(s)]


def test_writes_three_files(rec):
    out, summary, _ = rec
    assert sorted(p.name for p in out.parent.iterdir()) == ["take.gt.h5", "take.intrinsics.json", "take.mov"]
    assert summary["frames"] == N and summary["recording"] == str(out)


def test_streams_and_metadata(rec):
    out, _, _ = rec
    with av.open(str(out)) as c:
        v = c.streams.video
        assert len(v) == 2
        assert v[0].codec_context.name == "h264" and v[0].format.name == "yuv420p"
        assert v[1].codec_context.name == "png" and v[1].format.name == "gray16be"
        assert v[0].metadata.get("name") == "COLOR" and v[1].metadata.get("name") == "DEPTH"
        assert v[0].metadata.get("handler_name") == "COLOR"
        assert (v[0].width, v[0].height) == (160, 120) and (v[1].width, v[1].height) == (160, 120)
        assert float(v[0].average_rate) == 30.0
        meta = dict(c.metadata)
    assert json.loads(meta["intrinsics"]) == SMALL.to_dict()
    assert meta["depth_unit_m"] == "0.001"
    assert meta["generator"].startswith("glovelabel synth ") and "scene=easy seed=1 frames=4" in meta["generator"]
    assert json.loads(out.with_suffix(".intrinsics.json").read_text()) == SMALL.to_dict()


def test_depth_round_trips_to_millimetres(rec):
    out, _, frames = rec
    depth = _decode(out, 1)
    assert len(depth) == N
    for d, f in zip(depth, frames, strict=True):
        assert d.dtype == np.uint16
        assert np.array_equal(d, encode_depth_mm(f.depth))  # lossless
        valid = d > 0
        assert np.allclose(d[valid] / 1000.0, f.depth[valid], atol=0.0005)
        assert d[valid].min() >= 150 and d[valid].max() <= 1500


def test_colour_is_close_to_the_rendered_frame(rec):
    out, _, frames = rec
    color = _decode(out, 0)
    assert len(color) == N
    for c, f in zip(color, frames, strict=True):
        err = np.abs(c.astype(int) - f.color.astype(int)).mean()
        assert err < 8.0  # lossy H.264, but the same image


def test_ground_truth_file(rec):
    out, _, frames = rec
    depth = _decode(out, 1)
    with h5py.File(out.with_suffix(".gt.h5"), "r") as g:
        assert g.attrs["schema"] == "glovelabel.synth_gt" and g.attrs["complete"]
        assert g.attrs["scene"] == "easy" and g.attrs["seed"] == 1 and g.attrs["n_frames"] == N
        assert json.loads(g.attrs["intrinsics"]) == SMALL.to_dict()
        assert len(json.loads(g.attrs["glove_left_hsv"])) == 3 and len(json.loads(g.attrs["glove_right_rgb"])) == 3
        assert g["labels"].shape == (N, 120, 160) and g["labels"].chunks == (1, 120, 160)
        assert g["labels"].compression is not None
        np.testing.assert_allclose(g["timestamps"][:], np.arange(N) / 30.0)
        for i, f in enumerate(frames):
            lab = g["labels"][i]
            assert np.array_equal(lab, f.labels)
            assert (depth[i][lab != 0] > 0).all()  # GT agrees with the depth IN THE FILE
            for side in ("left", "right"):
                j = g[f"joints_{side}"][i]
                assert bool(g[f"visible_{side}"][i]) == f.visible[side]
                if f.visible[side]:
                    np.testing.assert_array_equal(j, f.joints[side])
                else:
                    assert np.isnan(j).all()
            assert np.isfinite(g["glove_hsv_left"][i]).all() and np.isfinite(g["light"][i]).all()


def test_same_seed_same_content(rec, tmp_path):
    out, _, _ = rec
    again = tmp_path / "again.mov"
    synthesize(again, N, 1, "easy", progress=False, intr=SMALL)
    for a, b in zip(_decode(out, 1), _decode(again, 1), strict=True):
        assert np.array_equal(a, b)
    for a, b in zip(_decode(out, 0), _decode(again, 0), strict=True):
        assert np.array_equal(a, b)
    with h5py.File(out.with_suffix(".gt.h5"), "r") as g1, h5py.File(again.with_suffix(".gt.h5"), "r") as g2:
        assert np.array_equal(g1["labels"][:], g2["labels"][:])
        assert np.array_equal(g1["joints_left"][:], g2["joints_left"][:], equal_nan=True)


def test_parallel_rendering_gives_the_same_recording(rec, tmp_path):
    out, _, _ = rec
    par = tmp_path / "par.mov"
    synthesize(par, N, 1, "easy", progress=False, intr=SMALL, jobs=2)
    for k in (0, 1):
        for a, b in zip(_decode(out, k), _decode(par, k), strict=True):
            assert np.array_equal(a, b)
    with h5py.File(out.with_suffix(".gt.h5"), "r") as g1, h5py.File(par.with_suffix(".gt.h5"), "r") as g2:
        assert np.array_equal(g1["labels"][:], g2["labels"][:])
        assert np.array_equal(g1["joints_right"][:], g2["joints_right"][:], equal_nan=True)


def test_mkv_layout(tmp_path):
    out = tmp_path / "take.mkv"
    synthesize(out, 2, 2, "hard", progress=False, intr=SMALL)
    frames = list(SyntheticSequence("hard", 2, 2, SMALL))
    with av.open(str(out)) as c:
        v = c.streams.video
        assert v[1].codec_context.name == "ffv1" and v[1].format.name == "gray16le"
        assert v[0].metadata["title"] == "COLOR" and v[1].metadata["title"] == "DEPTH"
        meta = {k.lower(): val for k, val in c.metadata.items()}  # Matroska upper-cases tag names
    assert json.loads(meta["intrinsics"]) == SMALL.to_dict() and meta["depth_unit_m"] == "0.001"
    for d, f in zip(_decode(out, 1), frames, strict=True):
        assert np.array_equal(d, encode_depth_mm(f.depth))


def test_refuses_to_overwrite_and_leaves_the_file(rec):
    out, _, _ = rec
    before = out.read_bytes()
    with pytest.raises(InputError, match="already exists"):
        synthesize(out, N, 1, "easy", progress=False, intr=SMALL)
    assert out.read_bytes() == before


def test_bad_arguments_raise_before_writing(tmp_path):
    with pytest.raises(ConfigError, match="--frames"):
        synthesize(tmp_path / "a.mov", 0, 1, "easy", progress=False, intr=SMALL)
    with pytest.raises(ConfigError, match="unknown --scene"):
        synthesize(tmp_path / "a.mov", 1, 1, "medium", progress=False, intr=SMALL)
    with pytest.raises(ConfigError, match="--jobs"):
        synthesize(tmp_path / "a.mov", 1, 1, "easy", progress=False, intr=SMALL, jobs=0)
    with pytest.raises(InputError, match="extension"):
        synthesize(tmp_path / "a.avi", 1, 1, "easy", progress=False, intr=SMALL)
    assert list(tmp_path.iterdir()) == []


def test_failure_midway_leaves_nothing(tmp_path, monkeypatch):
    calls = []
    orig = SyntheticSequence.frame

    def flaky(self, i):
        calls.append(i)
        if i == 1:
            raise RuntimeError("render crashed")
        return orig(self, i)

    monkeypatch.setattr(SyntheticSequence, "frame", flaky)
    with pytest.raises(RuntimeError):
        synthesize(tmp_path / "a.mov", 3, 1, "easy", progress=False, intr=SMALL)
    assert calls == [0, 1]
    assert list(tmp_path.iterdir()) == []  # no partial recording, GT or temp file


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "glovelabel.cli", "synth", *args], capture_output=True, text=True)


@pytest.mark.parametrize("args, message", [
    (["--frames", "0"], "--frames must be at least 1"),
    (["--scene", "medium"], "unknown --scene 'medium'"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, args, message):
    r = _cli(str(tmp_path / "x.mov"), *args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_cli_unwritable_and_existing_outputs(tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    r = _cli(str(blocker / "sub" / "x.mov"), "--frames", "1")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "cannot create output folder" in r.stderr
    existing = tmp_path / "x.mov"
    existing.write_bytes(b"precious")
    r = _cli(str(existing), "--frames", "1")
    assert r.returncode == 2 and "already exists" in r.stderr and "--force" in r.stderr
    assert existing.read_bytes() == b"precious"


@pytest.mark.slow
def test_cli_full_resolution(tmp_path):
    out = tmp_path / "full.mov"
    r = _cli(str(out), "--frames", "3", "--seed", "4", "--scene", "hard", "--quiet")
    assert r.returncode == 0, r.stderr
    with av.open(str(out)) as c:
        assert [(s.width, s.height) for s in c.streams.video] == [(640, 480), (640, 480)]
        assert c.streams.video[1].frames == 3
    with h5py.File(out.with_suffix(".gt.h5"), "r") as g:
        assert g["labels"].shape == (3, 480, 640)


def test_cli_killed_with_sigterm_leaves_nothing(tmp_path):
    import signal
    import time

    out = tmp_path / "killed.mov"
    p = subprocess.Popen([sys.executable, "-m", "glovelabel.cli", "synth", str(out), "--frames", "500", "-q"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while not any(tmp_path.iterdir()) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.1)  # wait until the temporary files exist
    assert p.poll() is None, p.stderr.read()
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=60) == 143
    assert list(tmp_path.iterdir()) == []


def test_bundled_sample_is_consistent(repo_root):
    sample = repo_root / "datasets" / "sample" / "sample.mov"
    if not sample.exists():
        pytest.skip("bundled sample not generated (make sample)")
    with av.open(str(sample)) as c:
        gen = c.metadata["generator"]
        depth = [f.to_ndarray() for f in c.decode(c.streams.video[1])]
    assert "scene=easy seed=7 frames=75" in gen and len(depth) == 75
    with h5py.File(sample.with_suffix(".gt.h5"), "r") as g:
        assert g.attrs["complete"] and g.attrs["generator"] == gen
        labels = g["labels"][:]
        assert g["visible_left"][:].all() and g["visible_right"][:].all()
    for d, lab in zip(depth, labels, strict=True):
        assert (d[lab != 0] > 0).all()
        assert (lab == 1).sum() > 1000 and (lab == 2).sum() > 1000


def test_converter_snippet_from_the_format_doc(tmp_path):
    # docs/formats/recording.md tells users to convert their own frames this way.
    from glovelabel.camera import Intrinsics
    from glovelabel.synth.recording import create_recording

    intr = Intrinsics(100.0, 100.0, 31.5, 23.5, 64, 48)
    rgb = np.full((48, 64, 3), (10, 200, 30), np.uint8)
    depth_m = np.full((48, 64), 0.8, np.float32)
    depth_m[:5] = np.nan
    with create_recording(tmp_path / "out.mov", intr, 30, "my-converter 1.0") as (rec, gt):
        assert gt is None
        for _ in range(3):
            rec.write(rgb, encode_depth_mm(depth_m))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.intrinsics.json", "out.mov"]
    d = _decode(tmp_path / "out.mov", 1)
    assert len(d) == 3 and (d[0][:5] == 0).all() and (d[0][5:] == 800).all()
