"""Paired A/B of `glovelabel ingest` speed: two source trees, the same recordings, interleaved.

On a shared machine (a training job on the other core, say) absolute frames/s move with the
load; what stays meaningful is the ratio of two runs made back to back. Each round runs
`ingest()` once from each tree (`--old`, `--new`: repository roots, e.g. a `git archive` of
the base commit and the working tree) in its own process, in alternating order, on each
recording, and prints frames/s (end to end, and the frame loop alone), the process's CPU
time per frame (steadier than wall time under load) and the new/old ratios per round; then
the median ratios over the rounds. The recordings are those of
`tools/bench/bench_ingest_speed.py` (`--frames` frames cycling through `--base` rendered
frames of `--scene`), made with the new tree and reused from `--workdir`.

    .venv/bin/python tools/bench/bench_ingest_ab.py --old /tmp/old --new . [--frames 300]
                                                    [--scene easy] [--rounds 5] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

_RUN = """
import json, sys, time
from glovelabel.ingest import IngestOptions, ingest
c0 = time.process_time()
res = ingest(sys.argv[1], IngestOptions(out_dir=sys.argv[2], force=True), progress=False)
cpu = time.process_time() - c0
print(json.dumps({"fps": res.fps, "loop_fps": res.loop_fps, "n": res.n_written, "cpu_ms": 1e3 * cpu / res.n_written}))
"""


def run(tree: Path, recording: Path, out: Path) -> dict:
    """One ingest of ``recording`` into ``out`` with the code of ``tree``, in a fresh process."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    p = subprocess.run([sys.executable, "-c", _RUN, str(recording), str(out)], env=env, capture_output=True,
                       text=True, cwd=tree)
    if p.returncode:
        raise SystemExit(f"{tree}: ingest failed:\n{p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True)
    ap.add_argument("--new", type=Path, required=True)
    ap.add_argument("--frames", default="300")
    ap.add_argument("--base", type=int, default=12)
    ap.add_argument("--scene", default="easy")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--workdir", type=Path, default=None)
    args = ap.parse_args()
    for t in (args.old, args.new):
        if not (t / "glovelabel" / "ingest").is_dir():
            print(f"error: {t} is not a repository root (no glovelabel/ingest)", file=sys.stderr)
            raise SystemExit(2)
    sys.path.insert(0, str(args.new.resolve()))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_ingest_speed import make_recording

    with tempfile.TemporaryDirectory(prefix="bench_ingest_ab_") as d:  # the outputs; removed at the end
        compare(args, Path(d), make_recording)


def compare(args, tmp: Path, make_recording) -> None:
    """The paired rounds of every ``--frames`` length; ingest outputs under ``tmp``, the
    recordings under ``--workdir`` (kept for the next run) or ``tmp``."""
    workdir = args.workdir or tmp
    workdir.mkdir(parents=True, exist_ok=True)
    for n in (int(v) for v in args.frames.split(",")):
        rec = make_recording(workdir, n, args.base, args.scene)
        ratios, loop_ratios, cpu_ratios = [], [], []
        print(f"{rec.name}: {n} frames, {args.rounds} rounds (old/new order alternates)")
        for r in range(args.rounds):
            order = [("old", args.old), ("new", args.new)][:: 1 if r % 2 == 0 else -1]
            got = {name: run(tree.resolve(), rec, tmp / f"out-{name}") for name, tree in order}
            ratios.append(got["new"]["fps"] / got["old"]["fps"])
            loop_ratios.append(got["new"]["loop_fps"] / got["old"]["loop_fps"])
            cpu_ratios.append(got["new"]["cpu_ms"] / got["old"]["cpu_ms"])
            print(f"  round {r}: old {got['old']['fps']:6.1f} fps ({got['old']['loop_fps']:6.1f} loop, "
                  f"{got['old']['cpu_ms']:5.1f} CPU ms/frame)  new {got['new']['fps']:6.1f} fps "
                  f"({got['new']['loop_fps']:6.1f} loop, {got['new']['cpu_ms']:5.1f} CPU ms/frame)  "
                  f"new/old {ratios[-1]:.3f} ({loop_ratios[-1]:.3f} loop, CPU {cpu_ratios[-1]:.3f})", flush=True)
        print(f"  median new/old: {statistics.median(ratios):.3f} frames/s end to end, "
              f"{statistics.median(loop_ratios):.3f} frame loop (range {min(ratios):.3f}-{max(ratios):.3f}); "
              f"CPU per frame {statistics.median(cpu_ratios):.3f} (range {min(cpu_ratios):.3f}-{max(cpu_ratios):.3f})")


if __name__ == "__main__":
    main()
