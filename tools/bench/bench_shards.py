"""Benchmark shard writing and random reads at 640x480 for each compression / colour setting.

Frames are the five real Redwood RGB-D frames (data/real/open3d-rgbd, 640x480, depth in mm,
with the sensor's own noise) cycled, with blob labels; without that folder, smooth synthetic
frames are used. Cycling is harmless: every frame is its own chunk, compressed on its own.

Prints, per setting: frames/s written (append + close) in wall and CPU time, MiB per frame,
random-read frames/s for depth+labels (what training reads) and for depth+labels+colour (what
review reads), the ratio of each CPU write rate to the default setting measured in the same
run, and then `glovelabel export` rates (png, handseg) from the default shard.

    .venv/bin/python tools/bench/bench_shards.py [--frames 300] [--reads 200]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from glovelabel.camera import Intrinsics  # noqa: E402
from glovelabel.export import export_frames, select_frames  # noqa: E402
from glovelabel.shards import DEFAULT_COMPRESSION, ShardMeta, ShardWriter, Status, open_shard  # noqa: E402

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "open3d-rgbd" / "redwood"
H, W = 480, 640


def load_frames(n_base: int = 5) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], str]:
    """(depth_m list, labels list, colour RGB list, source description)."""
    import cv2

    depths, colors = [], []
    if REAL.is_dir():
        for k in range(n_base):
            d = cv2.imread(str(REAL / "depth" / f"{k:05d}.png"), cv2.IMREAD_UNCHANGED)
            c = cv2.imread(str(REAL / "color" / f"{k:05d}.jpg"))
            if d is None or c is None or d.shape != (H, W):
                break
            depths.append(np.where(d > 0, d.astype(np.float32) / 1000, np.nan).astype(np.float32))
            colors.append(cv2.cvtColor(c, cv2.COLOR_BGR2RGB))
    src = f"{len(depths)} real Redwood frames" if depths else "synthetic frames"
    if not depths:
        yy, xx = np.mgrid[:H, :W]
        for k in range(n_base):
            depths.append((0.8 + 0.2 * np.sin(xx / 80 + k) * np.cos(yy / 60)).astype(np.float32))
            colors.append(np.stack([(xx + k * 10) % 256, yy % 256, (xx + yy) % 256], -1).astype(np.uint8))
    labels = []
    yy, xx = np.mgrid[:H, :W]
    for k in range(len(depths)):
        lab = np.zeros((H, W), np.uint8)
        lab[(xx - 200 - 10 * k) ** 2 + (yy - 240) ** 2 < 60 ** 2] = 1
        lab[(xx - 440 + 10 * k) ** 2 + (yy - 220) ** 2 < 70 ** 2] = 2
        labels.append(lab)
    return depths, labels, colors, src


def bench_write(path: Path, frames, n: int, color_format: str, compression: str) -> tuple[float, float]:
    """(frames/s of wall time, frames/s of this process's CPU time, all threads)."""
    depths, labels, colors = frames
    meta = ShardMeta("bench", "s0", "bench", "0" * 64, Intrinsics(525.0, 525.0, 319.5, 239.5, W, H))
    t0, c0 = time.perf_counter(), time.process_time()
    with ShardWriter(path, meta, color_format=color_format, compression=compression, overwrite=True) as w:
        for i in range(n):
            k = i % len(depths)
            w.append(depths[k], labels[k], colors[k], i, i / 30)
    return n / (time.perf_counter() - t0), n / (time.process_time() - c0)


def bench_read(path: Path, n_reads: int, with_color: bool) -> float:
    s = open_shard(path)
    idx = np.random.default_rng(1).integers(0, s.n_frames, n_reads)
    s.labels(0)  # open the file outside the timed loop
    t0 = time.perf_counter()
    for i in idx:
        s.depth(i)
        s.labels(i)
        if with_color and s.has_color:
            s.color(i)
    dt = time.perf_counter() - t0
    s.close()
    return n_reads / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames written per setting")
    ap.add_argument("--reads", type=int, default=200, help="random frame reads per setting")
    args = ap.parse_args()
    depths, labels, colors, src = load_frames()
    frames = (depths, labels, colors)
    # lzf + jpeg was the default before "deflate" (writer-side ISA-L chunks): the baseline row
    settings = [(DEFAULT_COMPRESSION, "jpeg"), ("lzf", "jpeg"), ("gzip-1", "jpeg"), ("none", "jpeg"),
                (DEFAULT_COMPRESSION, "none"), ("lzf", "none"), ("gzip-1", "none"), ("lzf", "raw"), ("gzip-1", "raw")]
    print(f"shard bench: {args.frames} frames 640x480 per setting from {src}, {args.reads} random reads, "
          f"{os.cpu_count()} CPUs")
    print("write fr/s = wall clock; CPU fr/s = frames per second of CPU time (all threads), which is what "
          "the writer costs an ingest sharing the cores; x default = ratio of CPU fr/s to the default's")
    print(f"{'compression':>11} {'colour':>6} {'write fr/s':>10} {'CPU fr/s':>8} {'x default':>9} {'MiB/frame':>9} "
          f"{'read d+l fr/s':>13} {'read d+l+c fr/s':>15}")
    base = None
    with tempfile.TemporaryDirectory() as tmp:
        bench_write(Path(tmp) / "warm.h5", frames, 10, "jpeg", DEFAULT_COMPRESSION)  # imports, caches
        for comp, cf in settings:
            p = Path(tmp) / f"{comp}-{cf}.h5"
            fps, cpu_fps = bench_write(p, frames, args.frames, cf, comp)
            base = cpu_fps if base is None else base
            size = p.stat().st_size / args.frames / 2**20
            r_dl = bench_read(p, args.reads, False)
            r_dlc = bench_read(p, args.reads, True)
            tag = " (default)" if (comp, cf) == (DEFAULT_COMPRESSION, "jpeg") else ""
            print(f"{comp:>11} {cf:>6} {fps:10.0f} {cpu_fps:8.0f} {cpu_fps / base:9.2f} {size:9.3f} {r_dl:13.0f} "
                  f"{r_dlc:15.0f}{tag}")
            if tag:
                default_path = p.with_name("default.h5")
                p.rename(default_path)
            else:
                p.unlink()
        for fmt in ("png", "handseg"):
            out = Path(tmp) / f"export-{fmt}"
            n = min(args.frames, 100)
            items = select_frames([open_shard(default_path)], [Status.UNREVIEWED], fmt)[:n]
            t0, c0 = time.perf_counter(), time.process_time()
            export_frames(items, out, fmt, progress=False)
            print(f"export {fmt:>7}: {n / (time.perf_counter() - t0):.0f} frames/s wall, "
                  f"{n / (time.process_time() - c0):.0f} per CPU-second (PNG encode in 2 threads)")


if __name__ == "__main__":
    main()
