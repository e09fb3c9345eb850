"""Benchmark the PSO hand-model fit (hpe_train.fit, thesis §4.7 and Table 2).

Synthetic sequences (``glovelabel.synth.scene.SyntheticSequence``, preset ``easy`` at
320x240: the sensor model on, each recording's own sampled HandShape, so the rendered hand
differs from the fitted default model) are rendered once; each variant then fits the LEFT
hand of every frame (mask = ground-truth labels == 1) and reports
  - CPU ms per frame (process time, this process) and wall ms,
  - mean fingertip error per sequence (cm, Table 2 style) and the mean joint error (mm),
over frames where the hand is visible with enough points. Variants:
  thesis          §4's schedule, init from the previous frame, eq. 6 only
  scratch         the same, every frame from the rest pose at the cloud's centre
  thesis+terms    the thesis schedule with the extra terms (intersection, smoothness, silhouette)
  refined         extra terms + LM refinement + re-initialisation when lost

Usage: PYTHONPATH=. .venv/bin/python tools/bench/bench_fit.py [--sequences 3] [--frames 30]
       [--variants thesis,refined] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from glovelabel.camera import Intrinsics  # noqa: E402
from glovelabel.synth.scene import SyntheticSequence  # noqa: E402
from hpe_train.fit import FitConfig, PSOEstimator, Weights  # noqa: E402

INTR = Intrinsics(241.42, 241.42, 160.0, 120.0, 320, 240)
TIPS = [4, 8, 12, 16, 20]

VARIANTS = {
    "thesis": FitConfig.thesis(),
    "scratch": FitConfig.thesis(from_scratch=True),
    "thesis+terms": FitConfig.thesis(weights=Weights.extras()),
    "refined": FitConfig.refined(),
}


def render_sequences(n_seq: int, n_frames: int, side: str) -> list[list[tuple]]:
    out = []
    lab = 1 if side == "left" else 2
    for s in range(n_seq):
        seq = SyntheticSequence("easy", seed=100 + s, n_frames=n_frames, intr=INTR)
        frames = []
        for f in seq:
            frames.append((f.depth, f.labels == lab, f.joints[side] * 1000.0, bool(f.visible[side])))
        out.append(frames)
    return out


def run_variant(cfg: FitConfig, seqs) -> dict:
    est = PSOEstimator(cfg)
    cpu, wall, tips, joints, per_seq = [], [], [], [], []
    for frames in seqs:
        est.reset()
        seq_tips = []
        for depth, mask, gt, _vis in frames:
            c0, w0 = time.process_time(), time.perf_counter()
            e = est.estimate(depth, mask, INTR, "left")
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - w0)
            if e.failure is not None:
                continue
            err = np.linalg.norm(e.joints_mm - gt, axis=1)
            seq_tips.append(err[TIPS].mean())
            joints.append(err.mean())
        per_seq.append(float(np.mean(seq_tips)) / 10.0 if seq_tips else float("nan"))
        tips += seq_tips
    return {"cpu_ms": 1e3 * float(np.median(cpu)), "wall_ms": 1e3 * float(np.median(wall)),
            "tip_cm": per_seq, "joint_mm": float(np.mean(joints)) if joints else float("nan"),
            "fitted": len(joints), "frames": sum(len(f) for f in seqs)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=3)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--threads", type=int, default=1, help="torch/BLAS threads (at most 2 here)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    seqs = render_sequences(args.sequences, args.frames, "left")
    print(f"rendered {args.sequences} x {args.frames} frames in {time.perf_counter() - t0:.0f} s")
    print(f"{'variant':14s} {'cpu ms':>7s} {'wall ms':>8s} {'joint mm':>9s}  fingertip cm per sequence  (fitted/frames)")
    for name in args.variants.split(","):
        r = run_variant(VARIANTS[name], seqs)
        tips = "  ".join(f"{v:5.2f}" for v in r["tip_cm"])
        print(f"{name:14s} {r['cpu_ms']:7.1f} {r['wall_ms']:8.1f} {r['joint_mm']:9.1f}  {tips}  ({r['fitted']}/{r['frames']})",
              flush=True)


if __name__ == "__main__":
    main()
