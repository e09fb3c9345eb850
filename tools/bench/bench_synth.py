"""Benchmark `glovelabel synth`: frames/s of rendering + sensor model + encoding at 640x480,
and decode-only frames/s of the written recordings with PyAV (the ingest reader's ceiling).

Prints one line per figure; the .mkv (FFV1) depth decode is reported as a ratio against the
.mov (PNG) one measured in the same run. Usage: .venv/bin/python tools/bench/bench_synth.py [--frames N]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def decode_fps(path: Path, which: str, repeat: int = 3) -> float:
    """Best of ``repeat`` decode-only passes: frames/s of stream ``which`` ("color", "depth", "both")."""
    import av

    best = 0.0
    for _ in range(repeat):
        with av.open(str(path)) as c:
            v = c.streams.video
            for s in v:
                s.thread_type = "AUTO"
            streams = {"color": (v[0],), "depth": (v[1],), "both": (v[0], v[1])}[which]
            n, t = 0, time.perf_counter()
            for f in c.decode(*streams):
                f.to_ndarray(format="rgb24") if f.format.name.startswith("yuv") else f.to_ndarray()
                n += 1
            dt = time.perf_counter() - t
        best = max(best, (n / len(streams)) / dt)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=15, help="frames to synthesise per scene (default 15)")
    args = ap.parse_args()

    from glovelabel.synth.recording import synthesize

    with tempfile.TemporaryDirectory() as d:
        paths = {}
        for scene, ext in (("easy", ".mov"), ("hard", ".mov"), ("easy", ".mkv")):
            out = Path(d) / f"{scene}-{ext[1:]}{ext}"  # own stem: each gets its own .gt.h5
            s = synthesize(out, args.frames, 0, scene, progress=False)
            paths[(scene, ext)] = out
            mb = out.stat().st_size / 1e6
            print(f"synth {scene}{ext}: {s['frames_per_s']:.2f} frames/s at 640x480 "
                  f"({args.frames} frames, {mb / args.frames * 1000:.0f} KB/frame)")
        # Parallel rendering: the same easy recording with 2 worker processes, as a ratio.
        base = None
        for jobs in (1, 2):
            s = synthesize(Path(d) / f"jobs{jobs}.mov", args.frames, 0, "easy", progress=False, jobs=jobs)
            base = base or s["frames_per_s"]
            print(f"synth easy.mov --jobs {jobs}: {s['frames_per_s']:.2f} frames/s "
                  f"({s['frames_per_s'] / base:.2f}x jobs 1, {os.cpu_count()} CPUs)")
        ref = None
        for (scene, ext), out in paths.items():
            fps = {w: decode_fps(out, w) for w in ("color", "depth", "both")}
            line = (f"decode {scene}{ext}: colour {fps['color']:.0f} frames/s, depth {fps['depth']:.0f} frames/s, "
                    f"both {fps['both']:.0f} frame pairs/s")
            if ext == ".mov" and ref is None:
                ref = fps["depth"]
            elif ext == ".mkv":
                line += f" (depth decode {fps['depth'] / ref:.2f}x the .mov's)"
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
