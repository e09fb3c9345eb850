"""Throughput of the pose training input pipeline (shard read + CoM crop + augmentation + heatmaps).

Prints crops/s single-process and through a DataLoader with 2 workers (batch 128, augmentation
on), plus the cost of the parts, on 9 pose shards (one per MSRA subject). Without --data it
writes 9 small shards of synthetic hand-like frames (320x240, discs around 21 joints) to a temp
folder. Target: >= 3000 crops/s on 2 workers, so loading does not starve a GPU that trains
CrossInfoMobileNet at ~0.6 ms/sample (thesis, GTX 1070).

    .venv/bin/python tools/bench/bench_pose_data.py [--data DIR] [--frames-per-subject 300]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np


def _fake_shards(out: Path, subjects: int, frames: int) -> None:
    from glovelabel.atomic import atomic_path
    from hpe_train.pose.msra import GESTURES, JOINT_NAMES, MSRA_INTRINSICS as K
    from hpe_train.pose.preprocess import center_of_mass
    from hpe_train.pose.shards import PoseShardWriter

    rng = np.random.default_rng(0)
    vv, uu = np.mgrid[0:K.height, 0:K.width]
    for s in range(subjects):
        with atomic_path(out / f"P{s}.h5") as tmp, PoseShardWriter(
                tmp, frames, intrinsics=K, subject=f"P{s}", gesture_names=GESTURES, joint_names=JOINT_NAMES,
                y_convention_source="down", source="bench") as w:
            for i in range(frames):
                c = np.array([rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(300, 450)])
                j = c + rng.normal(0, 35, (21, 3)) * [1, 1, 0.3]
                d = np.zeros((K.height, K.width), np.float32)
                for x, y, z in j:
                    u, v, r = K.fx * x / z + K.cx, K.fy * y / z + K.cy, K.fx * 12 / z
                    m = (uu - u) ** 2 + (vv - v) ** 2 <= r * r
                    d[m] = z - 8
                w.write(i, np.rint(d).astype(np.uint16), j, center_of_mass(d, K), i % 17, i)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="pose shard folder (default: synthetic, written to a temp dir)")
    ap.add_argument("--frames-per-subject", type=int, default=300)
    ap.add_argument("--batches", type=int, default=12, help="DataLoader batches timed")
    args = ap.parse_args()

    import torch

    from hpe_train.pose.dataset import PoseCropDataset
    from hpe_train.pose.heatmaps import make_heatmaps
    from hpe_train.pose.preprocess import crop_depth
    from hpe_train.pose.shards import open_dataset_dir

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            data = Path(tmp)
            t = time.perf_counter()
            _fake_shards(data, 9, args.frames_per_subject)
            print(f"wrote 9 synthetic shards x {args.frames_per_subject} frames in {time.perf_counter() - t:.1f} s")
        shards = list(open_dataset_dir(data).values())
        ds = PoseCropDataset(shards, augment=True, seed=0)
        n = len(ds)
        print(f"{len(shards)} shards, {n} frames")
        idx = np.random.default_rng(1).permutation(n)[: min(n, 1500)]

        s0 = shards[0]
        t = time.perf_counter()
        for i in idx[:500] % len(s0):
            s0.depth_mm(int(i))
        read_ms = (time.perf_counter() - t) / 500 * 1e3
        d = s0.depth_mm(0)
        t = time.perf_counter()
        for _ in range(500):
            img, info = crop_depth(d, s0.com[0], s0.intrinsics, 175.0, 33.0)
        crop_ms = (time.perf_counter() - t) / 500 * 1e3
        q = info.crop_px(s0.joints[0])
        t = time.perf_counter()
        for _ in range(500):
            make_heatmaps(q)
        hm_ms = (time.perf_counter() - t) / 500 * 1e3
        print(f"parts: shard read {read_ms:.3f} ms, crop+normalise {crop_ms:.3f} ms, heatmaps {hm_ms:.3f} ms (NumPy; training builds them on its device instead)")

        t, c = time.perf_counter(), time.process_time()
        for i in idx:
            ds[int(i)]
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        single = len(idx) / wall
        print(f"single process: {single:.0f} crops/s wall, {len(idx) / cpu:.0f} crops per CPU-second")

        # Workers are joined when the iterator is dropped, so their CPU time shows up in
        # RUSAGE_CHILDREN: on a shared machine that gives the rate two free cores would reach.
        loader = torch.utils.data.DataLoader(ds, batch_size=128, shuffle=True, num_workers=2, prefetch_factor=4)
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        it = iter(loader)
        next(it)  # worker start-up is not throughput
        t = time.perf_counter()
        got = 0
        for _ in range(min(args.batches, len(loader) - 1)):
            got += len(next(it)["depth"])
        loader_wall = time.perf_counter() - t
        del it
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        child_cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        rate = got / loader_wall
        per_core = (got + 128) / max(child_cpu, 1e-9) * 2  # 2 workers, each on its own core
        print(f"DataLoader, 2 workers, batch 128, augmentation on: {rate:.0f} crops/s wall "
              f"({rate / single:.2f}x single process); {per_core:.0f} crops/s on 2 free cores "
              f"(from worker CPU time); target >= 3000")
        print(f"machine load: wall/CPU of the single-process pass = {wall / cpu:.1f}x")

if __name__ == "__main__":
    main()
