"""MSRA15 reader, importer, y-convention detection and every bad-input case (via the real CLI)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hpe_train.pose.msra import (GESTURES, canonical_joints, detect_y_convention, read_depth_bin,
                                 read_joint_txt, sample_for_y_check, scan_subject)
from hpe_train.pose.shards import PoseShard, validate_shard


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hpe_train.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def test_reader_bit_exact(tmp_path, msra_writer):
    truth = msra_writer(tmp_path, subjects=("P0",), gestures=("1",), frames=2, y_convention="up")
    depths, joints = truth[("P0", "1")]
    for i in range(2):
        d = read_depth_bin(tmp_path / "P0" / "1" / f"{i:06d}_depth.bin")
        assert d.dtype == np.float32 and d.shape == (240, 320)
        assert np.array_equal(d, depths[i])  # bit-exact, including zeros outside the box
    stored = read_joint_txt(tmp_path / "P0" / "1" / "joint.txt")
    assert stored.shape == (2, 21, 3)
    assert np.array_equal(stored, joints)
    assert (stored[..., 2] < 0).all()  # MSRA stores negative z
    canon = canonical_joints(stored, "up")
    assert (canon[..., 2] > 0).all()
    assert np.array_equal(canon[..., 1], -stored[..., 1])


@pytest.mark.parametrize("conv", ["up", "down"])
def test_import_detects_y_convention_and_stores_y_down(tmp_path, msra_writer, conv):
    truth = msra_writer(tmp_path / "msra", subjects=("P0", "P3"), gestures=("1", "TIP"), frames=3,
                        y_convention=conv, seed=4)
    r = cli("import-msra", tmp_path / "msra", "-o", tmp_path / "out", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert f"y convention: {conv}" in r.stdout
    s = PoseShard(tmp_path / "out" / "P3.h5")
    assert s.subject == "P3" and len(s) == 6 and s.y_convention_source == conv
    assert [s.gesture_names[g] for g in s.gesture] == ["1"] * 3 + ["TIP"] * 3
    depths, stored = truth[("P3", "TIP")]
    canon = canonical_joints(stored, conv)
    np.testing.assert_array_equal(s.joints[3:], canon)
    # Canonical y is down: the projected joints land on the hand's pixels.
    uv = s.intrinsics.project(s.joints[3])
    on = depths[0][np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)] > 0
    assert on.mean() > 0.9
    np.testing.assert_array_equal(s.depth_mm(3), np.rint(depths[0]))  # uint16 mm on disk
    assert np.isfinite(s.com).all() and abs(s.com[3, 2] - depths[0][depths[0] > 0].mean()) < 30
    info = validate_shard(tmp_path / "out" / "P0.h5")
    assert info.frames == 6 and info.gestures == ("1", "TIP")


def test_y_detection_refuses_when_neither_fits(tmp_path, msra_writer):
    msra_writer(tmp_path, subjects=("P0",), gestures=("1",), frames=3)
    folders = scan_subject(tmp_path, "P0")
    depths, joints = sample_for_y_check(folders)
    assert detect_y_convention(depths, joints).convention == "up"
    shifted = joints.copy()
    shifted[..., 0] += 120.0  # joints 12 cm beside the hand: no y sign can explain that
    with pytest.raises(Exception, match="either y convention"):
        detect_y_convention(depths, shifted, where=tmp_path / "P0")
    # Through the CLI: one line, exit 2, names the subject folder.
    jt = tmp_path / "P0" / "1" / "joint.txt"
    lines = jt.read_text().splitlines()
    new = [lines[0]] + [" ".join(f"{float(v) + (120 if k % 3 == 0 else 0):.4f}" for k, v in enumerate(ln.split()))
                        for ln in lines[1:]]
    jt.write_text("\n".join(new) + "\n")
    r = cli("import-msra", tmp_path, "-o", tmp_path / "out")
    assert r.returncode == 2 and "either y convention" in r.stderr and "P0" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "out" / "P0.h5").exists()


def _bad_case(root: Path, case: str) -> tuple[list[str], str]:
    """Break a fresh dataset in one way; return extra CLI args and the expected message part."""
    g = root / "P0" / "1"
    if case == "missing_subject":
        return ["--subjects", "P0,P7"], f"{root / 'P7'}: subject folder missing"
    if case == "no_gestures":
        (root / "P2").mkdir()
        return [], f"{root / 'P2'}: no gesture folders"
    if case == "truncated_bin":
        b = g / "000001_depth.bin"
        b.write_bytes(b.read_bytes()[:-10])
        return [], f"{b}: truncated"
    if case == "box_outside":
        b = g / "000000_depth.bin"
        raw = bytearray(b.read_bytes())
        head = np.frombuffer(bytes(raw[:24]), "<u4").copy()
        head[4] = 321  # right > width
        raw[:24] = head.tobytes()
        b.write_bytes(bytes(raw))
        return [], f"{b}: box [left"
    jt = g / "joint.txt"
    lines = jt.read_text().splitlines()
    if case == "count_mismatch":
        jt.write_text("\n".join([str(int(lines[0]) + 1)] + lines[1:]) + "\n")
        return [], f"{jt}: line 1 says 21 frames but 20 joint lines follow"
    if case == "short_line":
        lines[16] = " ".join(lines[16].split()[:62])
        jt.write_text("\n".join(lines) + "\n")
        return [], f"{jt}:17: expected 63 numbers, got 62"
    if case == "non_number":
        parts = lines[4].split()
        parts[10] = "1.2.3"
        lines[4] = " ".join(parts)
        jt.write_text("\n".join(lines) + "\n")
        return [], f"{jt}:5: not a number: '1.2.3'"
    raise AssertionError(case)


CASES = ["missing_subject", "no_gestures", "truncated_bin", "box_outside", "count_mismatch", "short_line",
         "non_number"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_one_line_exit_2(tmp_path, msra_writer, case):
    root = tmp_path / "msra"
    msra_writer(root, subjects=("P0",), gestures=("1",), frames=20, seed=2)
    extra, expected = _bad_case(root, case)
    out = tmp_path / "out"
    r = cli("import-msra", root, "-o", out, *extra)
    assert r.returncode == 2, (r.stdout, r.stderr)
    err = " ".join(r.stderr.split())
    assert err.startswith("error: ") and expected in err, err
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (out / "P0.h5").exists()  # validation happens before anything is written


def test_refuses_overwrite_without_force(tmp_path, msra_writer):
    msra_writer(tmp_path / "m", subjects=("P0",), gestures=("1",), frames=2)
    out = tmp_path / "out"
    assert cli("import-msra", tmp_path / "m", "-o", out, "--no-progress").returncode == 0
    before = (out / "P0.h5").read_bytes()
    r = cli("import-msra", tmp_path / "m", "-o", out)
    assert r.returncode == 2 and "already exists; pass --force" in r.stderr
    assert (out / "P0.h5").read_bytes() == before
    # A failing forced import (truncated file) leaves the old shard untouched.
    b = tmp_path / "m" / "P0" / "1" / "000000_depth.bin"
    b.write_bytes(b.read_bytes()[:30])
    r = cli("import-msra", tmp_path / "m", "-o", out, "--force")
    assert r.returncode == 2 and (out / "P0.h5").read_bytes() == before
    assert PoseShard(out / "P0.h5").n == 2


def test_gesture_ids_follow_msra_order(pose_data):
    s = PoseShard(pose_data / "P1.h5")
    assert s.gesture_names == GESTURES
    assert sorted(set(s.gesture.tolist())) == [0, 1, 2]


def test_imports_synthetic_msra_both_conventions(tmp_path):
    """A2's generator (the SDF hand rendered in the MSRA15 format): both y conventions are
    detected, and they import to the same canonical joints."""
    synth = pytest.importorskip("hpe_train.synth_msra")
    shards = {}
    for conv in ("up", "down"):
        synth.write_msra_dataset(tmp_path / conv, subjects=1, gestures=2, frames=3, seed=0, y_convention=conv,
                                 progress=False)
        msgs = []
        from hpe_train.pose.msra import import_msra

        res = import_msra(tmp_path / conv, tmp_path / f"{conv}-shards", progress=False, log=msgs.append)
        assert msgs == [f"y convention: {conv}"] and res.frames == 6
        shards[conv] = PoseShard(tmp_path / f"{conv}-shards" / "P0.h5")
    np.testing.assert_allclose(shards["up"].joints, shards["down"].joints, atol=1e-3)
    np.testing.assert_array_equal(shards["up"].depth_mm(4), shards["down"].depth_mm(4))
    # Canonical y down: the joint centroid projects near the depth's pixel centroid.
    s = shards["up"]
    d = s.depth_mm(0)
    vs, us = np.nonzero(d > 0)
    uv = s.intrinsics.project(s.joints[0]).mean(0)
    assert np.hypot(uv[0] - us.mean(), uv[1] - vs.mean()) < 0.75 * np.sqrt(len(us) / np.pi)


def test_missing_gesture_folder_is_refused(tmp_path, msra_writer):
    import shutil

    msra_writer(tmp_path / "m", subjects=("P0", "P1"), gestures=("1", "IP"), frames=2)
    shutil.rmtree(tmp_path / "m" / "P1" / "IP")
    r = cli("import-msra", tmp_path / "m", "-o", tmp_path / "out")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{tmp_path / 'm' / 'P1' / 'IP'}: gesture folder missing (present for P0)" in " ".join(r.stderr.split())
    # Importing only the complete subject is fine.
    assert cli("import-msra", tmp_path / "m", "-o", tmp_path / "out", "--subjects", "P0",
               "--no-progress").returncode == 0
