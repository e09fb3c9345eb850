"""glovelabel validate | info | export | manifest: exit codes, JSON values, export layouts."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from glovelabel.camera import Intrinsics
from glovelabel.cli import app
from glovelabel.cliutil import run_app
from glovelabel.shards import ShardMeta, ShardWriter, Status, partial_path

H, W = 24, 32


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "glovelabel.cli", *map(str, args)], capture_output=True, text=True)


def _make(path, rec="rec01", subj="alice", statuses=(0, 1, 2, 3, 1), unit=0.001, start=100, seed=0,
          color_format="jpeg"):
    """A small shard; returns the frames written as (depth_m, labels, color, source_index, status)."""
    rng = np.random.default_rng(seed)
    meta = ShardMeta(recording_id=rec, subject_id=subj, source_file="/rec.mkv", source_sha256="0" * 64,
                     intrinsics=Intrinsics(30.0, 30.0, 16.0, 12.0, W, H), depth_unit_m=unit,
                     colour_model={"left": {"hue": [100, 120]}})
    frames = []
    with ShardWriter(path, meta, color_format=color_format) as w:
        for k, st in enumerate(statuses):
            depth = rng.uniform(0.3, 1.2, (H, W)).astype(np.float32)
            depth[0, :5] = np.nan
            labels = rng.choice(np.array([0, 0, 0, 1, 2], np.uint8), (H, W))
            color = np.full((H, W, 3), (40 + 10 * k, 120, 200), np.uint8)
            w.append(depth, labels, color, start + 2 * k, k / 30, status=st)
            frames.append((depth, labels, color, start + 2 * k, Status(st)))
    return frames


def test_validate_exit_codes(tmp_path):
    good = tmp_path / "good.h5"
    _make(good)
    r = _cli("validate", good)
    assert r.returncode == 0 and r.stdout.strip() == f"{good}: OK"
    # A writer process killed mid-way (os._exit: no close, no cleanup) leaves only the .partial file.
    kill = (f"import os, numpy as np; from glovelabel.shards import ShardWriter, ShardMeta; "
            f"from glovelabel.camera import Intrinsics; "
            f"w = ShardWriter({str(tmp_path / 'dead.h5')!r}, ShardMeta('r', 's', '', '', Intrinsics(1, 1, 0, 0, {W}, {H}))); "
            f"w.append(np.ones(({H}, {W}), np.float32), np.zeros(({H}, {W}), np.uint8), "
            f"np.zeros(({H}, {W}, 3), np.uint8), 0, 0.0); w._f.flush(); os._exit(9)")
    assert subprocess.run([sys.executable, "-c", kill]).returncode == 9
    assert partial_path(tmp_path / "dead.h5").exists() and not (tmp_path / "dead.h5").exists()
    # a folder holding a killed writer's partial file is not a complete set: never OK (issue 18)
    r = _cli("validate", tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{good}: valid shard, in an incomplete set" in r.stdout
    assert "dead.h5.partial: a shard still being written, or left by a killed writer" in r.stdout
    assert r.stderr.strip() == "error: the set is incomplete (1 problem(s))"
    r = _cli("validate", good, partial_path(tmp_path / "dead.h5"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].endswith(": OK") and "incomplete" in lines[1] and len(lines) == 2
    assert r.stderr.strip() == "error: 1 of 2 shard(s) invalid"



def test_validate_takes_a_manifest(tmp_path, capsys):
    from glovelabel.atomic import write_json
    from glovelabel.manifest import build_manifest

    _make(tmp_path / "a.h5")
    _make(tmp_path / "b.h5", rec="rec02")
    m = tmp_path / "subset.json"
    write_json(m, build_manifest([tmp_path / "b.h5"], root=tmp_path))
    assert run_app(app, ["validate", str(m)]) == 0
    assert capsys.readouterr().out.strip() == f"{tmp_path / 'b.h5'}: OK"  # exactly the shards it lists
    (tmp_path / "b.h5").unlink()
    assert run_app(app, ["validate", str(m)]) == 2
    err = capsys.readouterr().err.strip()
    assert "b.h5" in err and "missing" in err and len(err.splitlines()) == 1

def test_info_json_values(tmp_path, capsys):
    fa = _make(tmp_path / "a.h5", rec="recA", subj="alice")
    fb = _make(tmp_path / "b.h5", rec="recB", subj="bob", statuses=(1, 1, 3), seed=1)
    assert run_app(app, ["info", str(tmp_path / "a.h5"), str(tmp_path / "b.h5"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [s["recording_id"] for s in doc["shards"]] == ["recA", "recB"]
    for s, frames in zip(doc["shards"], (fa, fb), strict=True):
        px = np.bincount(np.concatenate([f[1].ravel() for f in frames]), minlength=3)
        assert s["class_pixels"] == {"background": px[0], "left": px[1], "right": px[2]}
        assert s["class_fractions"]["left"] == pytest.approx(px[1] / px.sum())
        st = np.bincount([int(f[4]) for f in frames], minlength=4)
        assert s["status"] == {"unreviewed": st[0], "accepted": st[1], "rejected": st[2], "edited": st[3]}
        assert s["n_frames"] == len(frames) and s["intrinsics"]["fx"] == 30.0
        assert s["source_frame_range"] == [100, 100 + 2 * (len(frames) - 1) + 1]
    t = doc["totals"]
    assert t["frames"] == 8 and t["status"] == {"unreviewed": 1, "accepted": 4, "rejected": 1, "edited": 2}
    assert t["subjects"] == ["alice", "bob"]
    all_px = np.bincount(np.concatenate([f[1].ravel() for f in fa + fb]), minlength=3)
    assert t["class_pixels"]["right"] == all_px[2]
    assert sum(t["class_fractions"].values()) == pytest.approx(1.0)


def test_info_table_and_bad_shard(tmp_path, capsys):
    _make(tmp_path / "a.h5")
    assert run_app(app, ["info", str(tmp_path / "a.h5")]) == 0
    assert "rec01" in capsys.readouterr().out
    (tmp_path / "junk.h5").write_bytes(b"nope")
    r = _cli("info", tmp_path / "junk.h5")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().startswith("error:") and "junk.h5" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_info_table_piped_keeps_long_names_on_one_line(tmp_path):
    # piped output is not folded to rich's 80-column default (the recording column once
    # came out one letter wide)
    _make(tmp_path / "a-long-recording-name-00000.h5", rec="a-long-recording-name", subj="subject-01")
    r = _cli("info", tmp_path / "a-long-recording-name-00000.h5")
    assert r.returncode == 0
    row = next(line for line in r.stdout.splitlines() if "a-long-recording-name-00000.h5" in line)
    assert "a-long-recording-name " in row and "subject-01" in row


def test_export_png_layout(tmp_path, capsys):
    frames = _make(tmp_path / "a.h5", unit=0.0005)  # half-millimetre units: export must convert to mm
    out = tmp_path / "out"
    assert run_app(app, ["export", str(tmp_path / "a.h5"), "--to", str(out)]) == 0
    assert "exported 3 frames (2 accepted, 1 edited)" in capsys.readouterr().out
    with open(out / "index.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["name", "recording", "frame", "status"]
    # Default --status accepted,edited: frames 1, 3, 4 of statuses (0, 1, 2, 3, 1).
    assert rows[1:] == [["rec01_000102", "rec01", "102", "accepted"], ["rec01_000106", "rec01", "106", "edited"],
                        ["rec01_000108", "rec01", "108", "accepted"]]
    for k in (1, 3, 4):
        depth_m, labels, color, src, _ = frames[k]
        name = f"rec01_{src:06d}.png"
        d = cv2.imread(str(out / "depth" / name), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16 and d.shape == (H, W)
        valid = ~np.isnan(depth_m)
        assert np.all(d[~valid] == 0)
        # Quantised twice: to 0.5 mm on write (<= 0.25 mm), then to 1 mm on export (<= 0.5 mm).
        assert np.max(np.abs(d[valid] - depth_m[valid] * 1000)) <= 0.75 + 1e-3
        lab = cv2.imread(str(out / "labels" / name), cv2.IMREAD_UNCHANGED)
        assert lab.dtype == np.uint8 and np.array_equal(lab, labels)
        col = cv2.cvtColor(cv2.imread(str(out / "color" / name)), cv2.COLOR_BGR2RGB)
        assert np.abs(col.astype(int) - color).max() <= 4
    assert sorted(p.name for p in (out / "depth").iterdir()) == [r[0] + ".png" for r in rows[1:]]


def test_export_handseg_swaps_labels(tmp_path):
    frames = _make(tmp_path / "a.h5", subj="alice", statuses=(1, 1))
    out = tmp_path / "hs"
    assert run_app(app, ["export", str(tmp_path / "a.h5"), "--to", str(out), "--format", "handseg"]) == 0
    names = sorted(p.name for p in (out / "images").iterdir())
    assert names == ["user-alice.00000000.png", "user-alice.00000001.png"]
    assert sorted(p.name for p in (out / "masks").iterdir()) == names
    for k, name in enumerate(names):
        m = cv2.imread(str(out / "masks" / name), cv2.IMREAD_UNCHANGED)
        ours = frames[k][1]
        assert np.array_equal(m == 1, ours == 2) and np.array_equal(m == 2, ours == 1)
        assert np.array_equal(m == 0, ours == 0)
        d = cv2.imread(str(out / "images" / name), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16 and d.shape == (H, W)


def test_export_nothing_selected_is_helpful_one_line(tmp_path):
    _make(tmp_path / "a.h5", statuses=(0, 0, 0))
    r = _cli("export", tmp_path / "a.h5", "--to", tmp_path / "out")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    msg = r.stderr.strip()
    assert len(msg.splitlines()) == 1
    assert "no frames with status accepted,edited" in msg and "all 3 unreviewed" in msg
    assert "--status unreviewed" in msg
    assert not (tmp_path / "out").exists()


def test_export_refuses_non_empty_dir_without_force(tmp_path, capsys):
    _make(tmp_path / "a.h5")
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert run_app(app, ["export", str(tmp_path / "a.h5"), "--to", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert run_app(app, ["export", str(tmp_path / "a.h5"), "--to", str(out), "--force",
                         "--status", "unreviewed,rejected"]) == 0
    assert len(list((out / "labels").iterdir())) == 2 and (out / "keep.txt").read_text() == "mine"


def test_export_bad_options(tmp_path, capsys):
    _make(tmp_path / "a.h5")
    assert run_app(app, ["export", str(tmp_path / "a.h5"), "--to", str(tmp_path / "o"), "--status", "maybe"]) == 2
    assert run_app(app, ["export", str(tmp_path / "a.h5"), "--to", str(tmp_path / "o"), "--format", "tiff"]) == 2
    err = capsys.readouterr().err
    assert "unknown status 'maybe'" in err and "--format must be one of png, handseg" in err
    assert not (tmp_path / "o").exists()


def test_manifest_command(tmp_path, capsys):
    _make(tmp_path / "a.h5", subj="alice")
    _make(tmp_path / "b.h5", rec="rec02", subj="bob", statuses=(1,))
    assert run_app(app, ["manifest", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "manifest.json").read_text())
    assert [(e["file"], e["subject_id"], e["n_frames"]) for e in doc["shards"]] == [("a.h5", "alice", 5),
                                                                                    ("b.h5", "bob", 1)]


def test_export_refuses_duplicate_frames_before_writing(tmp_path, capsys):
    _make(tmp_path / "a.h5")
    _make(tmp_path / "copy.h5")  # same recording id and source frames, e.g. an ingest run twice
    out = tmp_path / "out"
    assert run_app(app, ["export", str(tmp_path / "a.h5"), str(tmp_path / "copy.h5"), "--to", str(out)]) == 2
    err = capsys.readouterr().err
    assert "frame 102 of recording 'rec01' is also in" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
