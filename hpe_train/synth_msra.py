"""Synthetic hand-pose data in the exact MSRA15 layout and binary format (DESIGN §7).

``write_msra_dataset`` renders one RIGHT hand per frame with the SDF hand model
(``glovelabel.synth``) at 320x240, fx = fy = 241.42, cx = 160, cy = 120, and writes

    OUT/P0..P{K-1}/<gesture>/NNNNNN_depth.bin   6 uint32 (width, height, left, top, right,
                                                bottom) then float32 mm of the box, row-major
    OUT/P0..P{K-1}/<gesture>/joint.txt          N, then N lines of 63 floats (x y z mm), z < 0
    OUT/synth_msra.json                         the parameters (not part of MSRA; readers skip it)

Stored y follows ``y_convention``: ``"up"`` (the default; what the real MSRA15 files hold,
v = cy - f*y/z, as in the public V2V-PoseNet / DeepPrior++ loaders) writes y = -y_camera;
``"down"`` writes y = y_camera (v = cy + f*y/z). Stored z is always -z_camera.
See docs/formats/msra.md.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.errors import ConfigError, InputError

MSRA_INTRINSICS = Intrinsics(241.42, 241.42, 160.0, 120.0, 320, 240)
MSRA_GESTURES: tuple[str, ...] = ("1", "2", "3", "4", "5", "6", "7", "8", "9",
                                  "I", "IP", "L", "MP", "RP", "T", "TIP", "Y")
Y_CONVENTIONS = ("up", "down")
#: Viewpoint spreads: "msra" (the default: palm mostly towards the camera, as MSRA15) or
#: "wide" (larger tilts and, for 35 % of the gestures, the back of the hand towards the
#: camera: the views the demo meets, used for the shipped pose model; their depth also goes
#: through :func:`sensor_like`).
VIEWS = ("msra", "wide")
BOX_MARGIN_PX = 3

# Finger poses, degrees (base flex, base abduction towards the thumb, middle flex, distal flex).
_E = (0.0, 0.0, 5.0, 3.0)            # extended
_F = (85.0, 0.0, 100.0, 60.0)        # folded into the palm
_TF = (45.0, -15.0, 40.0, 45.0)      # thumb folded over the fingers
_TE = (-10.0, 25.0, -5.0, -5.0)      # thumb stretched out
_HALF = (45.0, 0.0, 55.0, 35.0)      # finger bent to meet the thumb


def _touch(f: int) -> tuple:
    # Thumb opposed towards finger f (0 index .. 3 little): more flexion and adduction for
    # the fingers further from it.
    return (35.0 + 6.0 * f, -5.0 - 6.0 * f, 25.0, 30.0)


def _pose(index, middle, ring, little, thumb) -> tuple:
    return (index, middle, ring, little, thumb)


#: Base articulation of each gesture: an approximation of MSRA15's 17 gestures (American
#: Sign Language numbers and letters), fingers in the order index, middle, ring, little, thumb.
GESTURE_POSES: dict[str, tuple] = {
    "1": _pose(_E, _F, _F, _F, _TF),
    "2": _pose((0, 10, 5, 3), (0, -8, 5, 3), _F, _F, _TF),
    "3": _pose((0, 10, 5, 3), (0, 0, 5, 3), (0, -10, 5, 3), _F, _TF),
    "4": _pose((0, 8, 5, 3), (0, 0, 5, 3), (0, -8, 5, 3), (0, -15, 5, 3), _TF),
    "5": _pose((0, 10, 5, 3), (0, 0, 5, 3), (0, -10, 5, 3), (0, -18, 5, 3), _TE),
    "6": _pose(_E, _E, _E, _HALF, _touch(3)),
    "7": _pose(_E, _E, _HALF, _E, _touch(2)),
    "8": _pose(_E, _HALF, _E, _E, _touch(1)),
    "9": _pose(_HALF, _E, _E, _E, _touch(0)),
    "I": _pose(_F, _F, _F, _E, _TF),
    "IP": _pose(_E, _F, _F, _E, _TF),
    "L": _pose(_E, _F, _F, _F, _TE),
    "MP": _pose(_F, _HALF, _F, _F, _touch(1)),
    "RP": _pose(_F, _F, _HALF, _F, _touch(2)),
    "T": _pose(_F, _F, _F, _F, (30.0, -5.0, 20.0, 20.0)),
    "TIP": _pose(_HALF, _F, _F, _F, _touch(0)),
    "Y": _pose(_F, _F, _F, _E, _TE),
}


def write_depth_bin(path: str | os.PathLike, depth_mm: np.ndarray, box: tuple[int, int, int, int]) -> None:
    """Write one MSRA ``*_depth.bin``: header (width, height, left, top, right, bottom) as
    little-endian uint32, then the float32 millimetres of ``depth_mm[top:bottom, left:right]``."""
    h, w = depth_mm.shape
    left, top, right, bottom = (int(v) for v in box)
    if not (0 <= left < right <= w and 0 <= top < bottom <= h):
        raise ValueError(f"box {box} does not fit a {w}x{h} image")
    head = np.array([w, h, left, top, right, bottom], dtype="<u4").tobytes()
    body = np.ascontiguousarray(depth_mm[top:bottom, left:right], dtype="<f4").tobytes()
    Path(path).write_bytes(head + body)


def write_joint_txt(path: str | os.PathLike, joints_cam_mm: np.ndarray, y_convention: str = "up") -> None:
    """Write ``joint.txt`` from (N, 21, 3) camera-space joints in mm (x right, y down, z forward)."""
    j = np.asarray(joints_cam_mm, dtype=np.float64).reshape(-1, 21, 3).copy()
    j[..., 2] = -j[..., 2]
    if y_convention == "up":
        j[..., 1] = -j[..., 1]
    lines = [str(len(j))] + [" ".join(f"{v:.4f}" for v in row.reshape(-1)) for row in j]
    Path(path).write_text("\n".join(lines) + "\n", encoding="ascii")


def hand_box(depth_mm: np.ndarray, margin: int = BOX_MARGIN_PX) -> tuple[int, int, int, int]:
    """(left, top, right, bottom), end-exclusive, of the nonzero pixels grown by ``margin`` px."""
    rows = np.flatnonzero(depth_mm.any(axis=1))
    cols = np.flatnonzero(depth_mm.any(axis=0))
    h, w = depth_mm.shape
    if rows.size == 0:
        return (w // 2, h // 2, w // 2 + 1, h // 2 + 1)
    return (max(0, int(cols[0]) - margin), max(0, int(rows[0]) - margin),
            min(w, int(cols[-1]) + 1 + margin), min(h, int(rows[-1]) + 1 + margin))


def _gesture_thetas(rng: np.random.Generator, gesture: str, n: int, shape, views: str = "msra") -> np.ndarray:
    """(n, 26) parameters: the gesture's articulation with smooth jitter, a smoothly varying
    global rotation, and the joint centroid placed 28-42 cm in front of the camera."""
    from glovelabel.synth.hand import N_DOF, forward_kinematics, theta_from
    from glovelabel.synth.motion import catmull_rom

    every = 15
    k = n // every + 2
    base = np.asarray(GESTURE_POSES[gesture], dtype=np.float64)
    art = catmull_rom(base.reshape(1, 20) + rng.normal(0.0, 6.0, (k, 20)), n, every).reshape(n, 5, 4)
    # MSRA15 shows the hand from many viewpoints: a per-gesture mean orientation plus drift.
    mean_rot = rng.normal(0.0, (25.0, 30.0, 30.0))
    if views == "wide":
        # Drawn after the "msra" draws, so the default datasets keep their exact bytes.
        mean_rot = mean_rot * 1.5 + (0.0, 180.0 if rng.random() < 0.35 else 0.0, 0.0)
    rot = catmull_rom(mean_rot + rng.normal(0.0, (15.0, 20.0, 20.0), (k, 3)), n, every)
    # Off-centre placement (up to ~45 px at 320x240) keeps the y sign detectable from the data:
    # a hand centred on row cy projects to the same row under both conventions.
    z = rng.uniform(0.30, 0.45, k)
    centre = catmull_rom(np.column_stack([rng.uniform(-0.13, 0.13, k) * z, rng.uniform(-0.13, 0.13, k) * z, z]),
                         n, every)
    out = np.empty((n, N_DOF))
    for i in range(n):
        t = theta_from((0.0, 0.0, 0.0), rot[i], art[i])
        t[3:] = np.clip(t[3:], 0.0, 1.0)
        c = forward_kinematics(t, shape, "right").mean(axis=0)
        t[0:3] = centre[i] - c
        out[i] = t
    return out


def render_msra_frame(theta: np.ndarray, shape, rng: np.random.Generator,
                      noise_mm: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Render one right hand: (depth float32 (240, 320) mm, 0 = background; joints (21, 3) mm).

    Depth gets gaussian noise of ``noise_mm`` and is rounded to whole mm (a sensor's output);
    joints are camera space, x right, y down, z forward.
    """
    from glovelabel.synth.render import HandInstance, Scene, render

    r = render(Scene(hands=(HandInstance(theta=tuple(theta), shape=shape, side="right"),)), MSRA_INTRINSICS,
               want_color=False)
    d = np.nan_to_num(r.depth.astype(np.float64), nan=0.0) * 1000.0
    hand = d > 0
    d[hand] = np.rint(d[hand] + rng.normal(0.0, noise_mm, int(hand.sum())))
    return d.astype(np.float32), (r.joints["right"] * 1000.0).astype(np.float32)


def sensor_like(depth_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A clean rendered hand (float32 mm, 0 = background) as a real sensor's depth cut out by a
    segmentation mask: noise of 0.5-2.5 mm, 1 or 2 mm steps, a hand edge that loses pixels
    (mask misses) or keeps flying ones (up to 60 mm behind the hand, where real ToF and SL depth
    mixes the hand with what is behind it) and a few small holes. Real sensor crops differ from a
    clean render this way (docs/demo.md, sim-to-real); the "wide" views use it."""
    import cv2

    d = depth_mm.astype(np.float32).copy()
    hand = d > 0
    if not hand.any():
        return d
    d[hand] += rng.normal(0.0, rng.uniform(0.5, 2.5), int(hand.sum())).astype(np.float32)
    step = float(rng.choice([1.0, 2.0]))
    d[hand] = np.rint(d[hand] / step) * step
    edge = hand & ~cv2.erode(hand.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    u = rng.random(d.shape)
    p_drop, p_fly = rng.uniform(0.0, 0.5), rng.uniform(0.0, 0.5)
    fly = edge & (u < p_fly)
    d[fly] += rng.uniform(0.0, 60.0, int(fly.sum())).astype(np.float32)
    d[edge & (u >= p_fly) & (u < p_fly + p_drop)] = 0.0
    holes = np.zeros(d.shape, np.uint8)
    ys, xs = np.nonzero(hand)
    for _ in range(int(rng.integers(0, 6))):
        k = int(rng.integers(0, len(ys)))
        cv2.circle(holes, (int(xs[k]), int(ys[k])), int(rng.integers(1, 4)), 1, -1)
    d[holes.astype(bool)] = 0.0
    return d


def _check_args(out_dir: Path, subjects: int, gestures: int, frames: int, seed: int, y_convention: str,
                force: bool, views: str = "msra") -> None:
    if not 1 <= subjects <= 99:
        raise ConfigError(f"--subjects must be in 1..99, got {subjects}")
    if not 1 <= gestures <= len(MSRA_GESTURES):
        raise ConfigError(f"--gestures must be in 1..{len(MSRA_GESTURES)}, got {gestures}")
    if not 1 <= frames <= 999999:
        raise ConfigError(f"--frames must be in 1..999999, got {frames}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    if views not in VIEWS:
        raise ConfigError(f"views must be one of {', '.join(VIEWS)}, got {views!r}")
    if y_convention not in Y_CONVENTIONS:
        raise ConfigError(f"--y-convention must be 'up' or 'down', got {y_convention!r}")
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(out_dir, "exists and is not a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not force:
        raise InputError(out_dir, "already exists and is not empty (pass --force to replace it)")
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(out_dir.parent, f"cannot create folder ({e.strerror or e})") from None
    if not os.access(out_dir.parent, os.W_OK | os.X_OK):
        raise InputError(out_dir.parent, "folder is not writable")


def write_msra_dataset(out_dir: str | os.PathLike, subjects: int, gestures: int, frames: int, seed: int,
                       y_convention: str = "up", progress: bool = True, force: bool = False,
                       views: str = "msra") -> dict:
    """Write a synthetic MSRA15-format dataset to ``out_dir``; return a summary dict.

    ``subjects`` K gives P0..P{K-1} (each its own hand shape), ``gestures`` G the first G of
    :data:`MSRA_GESTURES`, ``frames`` F frames per gesture. The dataset is built in a temporary
    folder beside ``out_dir`` and renamed into place when complete; an existing non-empty
    ``out_dir`` is only replaced with ``force``. Deterministic in ``seed``.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from glovelabel import __version__
    from glovelabel.synth.hand import HandShape

    out_dir = Path(out_dir)
    _check_args(out_dir, subjects, gestures, frames, seed, y_convention, force, views)
    names = MSRA_GESTURES[:gestures]
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=out_dir.parent))
    try:
        cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
        with Progress(*cols, disable=not progress) as bar:
            task = bar.add_task("synth-msra", total=subjects * gestures * frames)
            for s in range(subjects):
                shape = HandShape.sample(np.random.default_rng([seed, 1, s]))
                for g, name in enumerate(names):
                    rng = np.random.default_rng([seed, 2, s, g])
                    folder = tmp / f"P{s}" / name
                    folder.mkdir(parents=True)
                    thetas = _gesture_thetas(rng, name, frames, shape, views)
                    sensor_rng = np.random.default_rng([seed, 3, s, g])  # the "msra" bytes stay as they were
                    joints = np.empty((frames, 21, 3), np.float32)
                    for i in range(frames):
                        depth, joints[i] = render_msra_frame(thetas[i], shape, rng)
                        if views == "wide":
                            depth = sensor_like(depth, sensor_rng)
                        write_depth_bin(folder / f"{i:06d}_depth.bin", depth, hand_box(depth))
                        bar.advance(task)
                    write_joint_txt(folder / "joint.txt", joints, y_convention)
        summary = {
            "generator": f"hpe-train synth-msra {__version__}", "seed": seed, "subjects": subjects,
            "gestures": list(names), "frames_per_gesture": frames, "total_frames": subjects * gestures * frames,
            "y_convention": y_convention, "views": views, "intrinsics": MSRA_INTRINSICS.to_dict(), "hand": "right",
            "depth_unit": "mm", "joint_order": "wrist, index/middle/ring/little mcp-pip-dip-tip, thumb mcp-pip-dip-tip",
        }
        (tmp / "synth_msra.json").write_text(json.dumps(summary, indent=2) + "\n")
        _replace_dir(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {**summary, "out_dir": str(out_dir), "seconds": time.perf_counter() - t0}


def _replace_dir(new: Path, target: Path) -> None:
    """Rename ``new`` onto ``target``; an existing ``target`` is moved aside first and then removed."""
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
        os.rmdir(old)
        os.replace(target, old)
    os.replace(new, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def main(argv: list[str]) -> int:
    """``python -m hpe_train.synth_msra OUT --subjects K --gestures G --frames F --seed S [--views wide]``:
    the ``hpe-train synth-msra`` command with the viewpoint choice (tools/train_models.sh)."""
    import argparse

    from glovelabel.cliutil import print_error
    from glovelabel.errors import GloveLabelError

    ap = argparse.ArgumentParser(prog="python -m hpe_train.synth_msra")
    ap.add_argument("out_dir")
    for name in ("subjects", "gestures", "frames", "seed"):
        ap.add_argument(f"--{name}", type=int, required=True)
    ap.add_argument("--views", default="msra", choices=VIEWS)
    a = ap.parse_args(argv)
    try:
        s = write_msra_dataset(a.out_dir, a.subjects, a.gestures, a.frames, a.seed, views=a.views)
    except GloveLabelError as e:
        print_error(str(e))
        return 2
    print(f"wrote {s['total_frames']} frames to {a.out_dir} in {s['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
