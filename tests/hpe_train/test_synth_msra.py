"""Synthetic MSRA15-format datasets: layout, bit-exact binary format, joints, conventions."""

from __future__ import annotations

import filecmp
import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from glovelabel.errors import ConfigError, InputError
from hpe_train.synth_msra import (MSRA_GESTURES, MSRA_INTRINSICS, write_depth_bin, write_joint_txt,
                                  write_msra_dataset)

K, G, F = 2, 3, 2


def read_bin(path: Path) -> tuple[tuple[int, ...], np.ndarray]:
    """Independent reader: 6 little-endian uint32, then float32 box, row-major."""
    raw = path.read_bytes()
    head = struct.unpack("<6I", raw[:24])
    w, h, left, top, right, bottom = head
    box = np.frombuffer(raw[24:], dtype="<f4")
    assert box.size == (right - left) * (bottom - top)
    return head, box.reshape(bottom - top, right - left)


def read_joints(path: Path) -> np.ndarray:
    lines = path.read_text().split("\n")
    n = int(lines[0])
    rows = [list(map(float, ln.split())) for ln in lines[1:] if ln.strip()]
    assert len(rows) == n and all(len(r) == 63 for r in rows)
    return np.array(rows).reshape(n, 21, 3)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("msra") / "up"
    summary = write_msra_dataset(root, K, G, F, seed=5, progress=False)
    return root, summary


def test_layout_and_summary(dataset):
    root, s = dataset
    assert sorted(p.name for p in root.iterdir()) == ["P0", "P1", "synth_msra.json"]
    for k in range(K):
        assert sorted(p.name for p in (root / f"P{k}").iterdir()) == sorted(MSRA_GESTURES[:G])
        for g in MSRA_GESTURES[:G]:
            names = sorted(p.name for p in (root / f"P{k}" / g).iterdir())
            assert names == [f"{i:06d}_depth.bin" for i in range(F)] + ["joint.txt"]
    assert s["total_frames"] == K * G * F and s["y_convention"] == "up"
    assert json.loads((root / "synth_msra.json").read_text())["gestures"] == list(MSRA_GESTURES[:G])


def test_write_depth_bin_is_bit_exact(tmp_path):
    rng = np.random.default_rng(0)
    img = np.zeros((240, 320), np.float32)
    img[50:90, 100:160] = rng.uniform(200, 800, (40, 60)).astype(np.float32)
    write_depth_bin(tmp_path / "x.bin", img, (98, 47, 163, 95))
    head, box = read_bin(tmp_path / "x.bin")
    assert head == (320, 240, 98, 47, 163, 95)
    assert box.tobytes() == np.ascontiguousarray(img[47:95, 98:163]).tobytes()
    assert (tmp_path / "x.bin").stat().st_size == 24 + 4 * 65 * 48


def test_depth_files_hold_one_hand_inside_the_box(dataset):
    root, _ = dataset
    for path in sorted(root.glob("P*/*/*_depth.bin")):
        (w, h, left, top, right, bottom), box = read_bin(path)
        assert (w, h) == (320, 240) and 0 <= left < right <= 320 and 0 <= top < bottom <= 240
        assert box.dtype == np.float32 and np.isfinite(box).all()
        hand = box > 0
        assert hand.sum() > 300
        assert 150 < box[hand].min() and box[hand].max() < 700  # a hand 30-45 cm away, mm
        assert np.array_equal(box[hand], np.rint(box[hand]))  # whole millimetres
        # the box is the hand's bounding box grown by a small margin, clipped to the image
        rows, cols = np.flatnonzero(hand.any(1)), np.flatnonzero(hand.any(0))
        assert rows[0] <= 3 and cols[0] <= 3 and len(box) - 1 - rows[-1] <= 3 and box.shape[1] - 1 - cols[-1] <= 3


def test_joint_txt_round_trips(tmp_path):
    rng = np.random.default_rng(1)
    j = rng.uniform(-80, 80, (5, 21, 3))
    j[..., 2] += 400.0
    write_joint_txt(tmp_path / "up.txt", j, "up")
    write_joint_txt(tmp_path / "down.txt", j, "down")
    up, down = read_joints(tmp_path / "up.txt"), read_joints(tmp_path / "down.txt")
    np.testing.assert_allclose(up[..., 0], j[..., 0], atol=1e-4)
    np.testing.assert_allclose(up[..., 1], -j[..., 1], atol=1e-4)
    np.testing.assert_allclose(down[..., 1], j[..., 1], atol=1e-4)
    np.testing.assert_allclose(up[..., 2], -j[..., 2], atol=1e-4)  # MSRA stores z negative
    assert (up[..., 2] < 0).all()


def test_projected_joints_land_on_the_hand(dataset):
    root, _ = dataset
    intr = MSRA_INTRINSICS
    offsets = []
    for gdir in sorted(root.glob("P*/*")):
        stored = read_joints(gdir / "joint.txt")
        assert stored.shape == (F, 21, 3) and (stored[..., 2] < 0).all()
        cam = stored * np.array([1.0, -1.0, -1.0])  # y up, z negative -> camera (y down, z forward)
        for i in range(F):
            (w, h, left, top, right, bottom), box = read_bin(gdir / f"{i:06d}_depth.bin")
            img = np.zeros((h, w), np.float32)
            img[top:bottom, left:right] = box
            uv = np.rint(intr.project(cam[i])).astype(int)
            on = [img[max(v - 3, 0):v + 4, max(u - 3, 0):u + 4].any() for u, v in uv]
            assert np.mean(on) >= 0.9, (gdir, i)
            # joints lie inside the hand: behind the visible surface at their pixel
            vis = [img[v, u] for u, v in uv if 0 <= v < h and 0 <= u < w and img[v, u] > 0]
            z = [cam[i][k, 2] for k, (u, v) in enumerate(uv) if 0 <= v < h and 0 <= u < w and img[v, u] > 0]
            assert np.median(np.subtract(z, vis)) > -2.0
            vs, us = np.nonzero(img)
            offsets.append(np.hypot(uv[:, 0].mean() - us.mean(), uv[:, 1].mean() - vs.mean()))
    assert np.median(offsets) < 25.0  # joint centroid near the depth centre of mass (px)


def test_same_seed_same_bytes_and_y_convention(dataset, tmp_path):
    root, _ = dataset
    again = tmp_path / "again"
    write_msra_dataset(again, K, G, F, seed=5, progress=False)
    down = tmp_path / "down"
    write_msra_dataset(down, K, G, F, seed=5, y_convention="down", progress=False)
    for p in sorted(root.glob("P*/*/*_depth.bin")):
        rel = p.relative_to(root)
        assert filecmp.cmp(p, again / rel, shallow=False)
        assert filecmp.cmp(p, down / rel, shallow=False)  # depth does not depend on the y sign
    for p in sorted(root.glob("P*/*/joint.txt")):
        rel = p.relative_to(root)
        assert filecmp.cmp(p, again / rel, shallow=False)
        a, b = read_joints(p), read_joints(down / rel)
        np.testing.assert_allclose(a[..., 1], -b[..., 1], atol=1e-4)
        np.testing.assert_allclose(a[..., [0, 2]], b[..., [0, 2]], atol=1e-4)


def test_subjects_have_different_hands(dataset):
    root, _ = dataset
    a = read_joints(root / "P0" / "1" / "joint.txt")[0]
    b = read_joints(root / "P1" / "1" / "joint.txt")[0]
    # middle finger length along its bones (mcp-pip-dip-tip), mm: pose-independent
    length = [sum(np.linalg.norm(j[k + 1] - j[k]) for k in (5, 6, 7)) for j in (a, b)]
    assert 60 < min(length) and max(length) < 110 and abs(length[0] - length[1]) > 0.5


def test_bad_arguments(tmp_path):
    with pytest.raises(ConfigError, match="--gestures"):
        write_msra_dataset(tmp_path / "a", 1, 18, 1, 0, progress=False)
    with pytest.raises(ConfigError, match="--y-convention"):
        write_msra_dataset(tmp_path / "a", 1, 1, 1, 0, y_convention="sideways", progress=False)
    with pytest.raises(ConfigError, match="--frames"):
        write_msra_dataset(tmp_path / "a", 1, 1, 0, 0, progress=False)
    assert not (tmp_path / "a").exists()


def test_refuses_non_empty_folder_and_force_replaces_it(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        write_msra_dataset(out, 1, 1, 1, 0, progress=False)
    assert (out / "keep.txt").read_text() == "mine"
    write_msra_dataset(out, 1, 1, 1, 0, progress=False, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["P0", "synth_msra.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temp folders left behind


def test_cli_one_line_errors(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hpe_train.cli", "synth-msra", str(tmp_path / "x"), "-g", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "--gestures must be in 1..17" in r.stderr
