"""Pose shards from ``glovelabel synth`` scenes: every visible hand of every frame as a pose frame.

The MSRA-like data (:mod:`hpe_train.synth_msra`) renders a lone right hand; a recording shows a
hand at the end of a forearm and sleeve, in front of a body, lit by a real sensor's artefacts,
seen from where a person holds their hands in front of a camera. A pose network trained on the
lone hands alone was no better than the mean pose on such hands (docs/models.md), so the shipped
model also trains on these: the scene's depth cut out by the renderer's ground-truth mask of one
hand (what the demo crops around a HandSeg mask), left hands mirrored onto right ones as the demo
does (image flipped, x negated; the scenes' principal point is the image centre, so the
intrinsics stay the same).

One shard per recording, subject ``S<k>``; ``gesture`` says which hand a frame came from
(``left-mirrored`` / ``right``). Recordings alternate the ``easy`` and ``hard`` scene and draw
their own sensor (:func:`hpe_train.seg.synthdata.random_sensor`), as the shipped HandSeg's data.

    python -m hpe_train.pose.scenedata OUT --recordings 16 --frames 60 --seed 5000
    python -m hpe_train.pose.scenedata mix OUT DATASET_DIR...   # one dataset of several folders
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

SIDES = ("left-mirrored", "right")
MIN_PIXELS = 150  #: a hand with fewer labelled pixels (at 320x240) is skipped: too little to crop


def hand_frame(depth_m: np.ndarray, labels: np.ndarray, joints_m: np.ndarray, side: str):
    """One hand of a rendered frame as a pose frame: (depth mm float32, 0 elsewhere; joints mm
    (21, 3)), mirrored onto a right hand for ``side == "left"``; None below :data:`MIN_PIXELS`."""
    mask = (labels == (1 if side == "left" else 2)) & np.isfinite(depth_m)
    if int(mask.sum()) < MIN_PIXELS:
        return None
    hand_mm = np.where(mask, np.nan_to_num(depth_m) * np.float32(1000.0), np.float32(0.0)).astype(np.float32)
    joints = joints_m.astype(np.float64) * 1000.0
    if side == "left":
        hand_mm, joints = hand_mm[:, ::-1].copy(), joints * np.array([-1.0, 1.0, 1.0])
    return hand_mm, joints.astype(np.float32)


def _recording_hands(k: int, seed: int, frames: int, intr) -> list[tuple[np.ndarray, np.ndarray, int, int]]:
    from dataclasses import replace

    from glovelabel.synth.scene import SyntheticSequence, get_preset
    from hpe_train.seg.synthdata import random_sensor

    base = get_preset("easy" if k % 2 == 0 else "hard")
    preset = replace(base, sensor=random_sensor(np.random.default_rng([seed + k, 77]), base.sensor))
    out = []
    for f in SyntheticSequence(preset, seed + k, frames, intr):
        for gid, side in enumerate(("left", "right")):
            got = hand_frame(f.depth, f.labels, f.joints[side], side) if f.visible[side] else None
            if got is not None:
                out.append((*got, gid, f.index))
    return out


def _write(dst: Path, subject: str, hands, intr, params: dict) -> None:
    from glovelabel.atomic import atomic_path
    from glovelabel.camera import depth_to_uint16
    from glovelabel.joints import JOINT_NAMES
    from hpe_train.pose.preprocess import center_of_mass
    from hpe_train.pose.shards import PoseShardWriter

    with atomic_path(dst, suffix=".h5.tmp") as tmp:
        with PoseShardWriter(tmp, len(hands), intrinsics=intr, subject=subject, gesture_names=SIDES,
                             joint_names=tuple(JOINT_NAMES), y_convention_source="down",
                             source=f"glovelabel synth scenes ({subject})", params=params) as w:
            for i, (d, joints, gid, frame) in enumerate(hands):
                com = center_of_mass(d, intr)
                raw = depth_to_uint16(np.where(d > 0, d / 1000.0, np.nan).astype(np.float32))
                w.write(i, raw, joints, joints.mean(0) if com is None else com, gid, frame)


def render_pose_shards(out_dir: str | os.PathLike, recordings: int, frames: int, seed: int,
                       size: tuple[int, int] = (320, 240), progress: bool = True) -> list[Path]:
    """Render ``recordings`` scenes (seed ``seed + k``) of ``frames`` frames into
    ``out_dir/S<k>.h5`` plus a manifest. A shard already there is kept (a rerun continues)."""
    from rich.progress import Progress

    from glovelabel.synth.scene import DEFAULT_INTRINSICS
    from hpe_train.pose.shards import validate_shard, write_manifest

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    intr = DEFAULT_INTRINSICS.resized(*size)
    paths = [out_dir / f"S{k}.h5" for k in range(recordings)]
    with Progress(disable=not progress) as bar:
        task = bar.add_task(f"render {out_dir}", total=recordings)
        for k, dst in enumerate(paths):
            if not dst.exists():
                params = {"scene": "easy" if k % 2 == 0 else "hard", "seed": seed + k, "frames": frames,
                          "labels": "renderer ground truth", "size": list(size)}
                _write(dst, f"S{k}", _recording_hands(k, seed, frames, intr), intr, params)
            bar.advance(task)
    write_manifest(out_dir, [validate_shard(p) for p in paths],
                   {"source": "hpe_train.pose.scenedata", "recordings": recordings, "frames": frames, "seed": seed})
    return paths


def mix(out_dir: str | os.PathLike, sources: list[str | os.PathLike]) -> Path:
    """One pose dataset folder listing the shards of several (relative links and a manifest), so
    ``hpe-train pose train --data`` trains on all of them; subjects must be distinct."""
    from glovelabel.errors import ShardError
    from hpe_train.pose.shards import open_dataset_dir, validate_shard, write_manifest

    out_dir = Path(out_dir)
    shards = {}
    for src in sources:  # everything checked before anything is written
        for subject, shard in open_dataset_dir(src).items():
            if subject in shards or any(s.path.name == shard.path.name for s in shards.values()):
                raise ShardError(shard.path, f"subject {subject} (or its file name) appears in two shards")
            shards[subject] = shard
    out_dir.mkdir(parents=True, exist_ok=True)
    infos = []
    for shard in shards.values():
        link = out_dir / shard.path.name
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(os.path.relpath(shard.path.resolve(), out_dir.resolve()))
        infos.append(validate_shard(link))
    write_manifest(out_dir, infos, {"source": "hpe_train.pose.scenedata mix", "from": [str(s) for s in sources]})
    return out_dir


def main(argv: list[str]) -> int:
    import argparse

    from glovelabel.cliutil import print_error
    from glovelabel.errors import ConfigError, GloveLabelError

    try:
        if argv[:1] == ["mix"]:
            if len(argv) < 3:
                raise ConfigError("usage: python -m hpe_train.pose.scenedata mix OUT DATASET_DIR...")
            print(f"mixed into {mix(argv[1], argv[2:])}")
            return 0
        ap = argparse.ArgumentParser(prog="python -m hpe_train.pose.scenedata")
        ap.add_argument("out_dir")
        ap.add_argument("--recordings", type=int, required=True)
        ap.add_argument("--frames", type=int, required=True)
        ap.add_argument("--seed", type=int, required=True)
        ap.add_argument("--quiet", action="store_true")
        a = ap.parse_args(argv)
        if a.recordings < 1 or a.frames < 1 or a.seed < 0:
            raise ConfigError("--recordings and --frames must be >= 1 and --seed >= 0")
        paths = render_pose_shards(a.out_dir, a.recordings, a.frames, a.seed, progress=not a.quiet)
        print(f"{len(paths)} pose shard(s) in {a.out_dir}")
        return 0
    except GloveLabelError as e:
        print_error(e)
        return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
