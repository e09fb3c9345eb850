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
  refined-datascale  the same with the scale chosen by the data term alone (before issue 16's
                  second part)

Usage: PYTHONPATH=. .venv/bin/python tools/bench/bench_fit.py [--sequences 3] [--frames 30]
       [--variants thesis,refined] [--threads 1] [--first-seed 100] [--markdown]

  network: ...    the pose network (--network, default the shipped pose model) on
                  the same frames and masks, one thread (no scale: it has none)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from glovelabel.camera import Intrinsics  # noqa: E402
from glovelabel.synth.hand import HandShape  # noqa: E402
from glovelabel.synth.scene import SyntheticSequence  # noqa: E402
from hpe_train.fit import FitConfig, PSOEstimator, Weights  # noqa: E402
from hpe_train.infer.weights import DEFAULT_FILES, MODELS_DIR  # noqa: E402

SHIPPED_POSE = MODELS_DIR / DEFAULT_FILES["pose"]
INTR = Intrinsics(241.42, 241.42, 160.0, 120.0, 320, 240)
TIPS = [4, 8, 12, 16, 20]
TRUE_SCALES: list[float] = []

VARIANTS = {
    "thesis": FitConfig.thesis(),
    "scratch": FitConfig.thesis(from_scratch=True),
    "thesis+terms": FitConfig.thesis(weights=Weights.extras()),
    "refined": FitConfig.refined(),
    "refined-datascale": FitConfig.refined(scale_silhouette=0.0),
}


def true_scale(shape: HandShape) -> float:
    """The rendered hand's size relative to the default model (summed bone lengths)."""
    d = HandShape.default()
    return float(np.sum(shape.bone_lengths) / np.sum(d.bone_lengths))


def render_sequences(n_seq: int, n_frames: int, side: str, first_seed: int = 100) -> list[list[tuple]]:
    out = []
    lab = 1 if side == "left" else 2
    for s in range(n_seq):
        seq = SyntheticSequence("easy", seed=first_seed + s, n_frames=n_frames, intr=INTR)
        TRUE_SCALES.append(true_scale(seq.layout.shapes[side]))
        frames = []
        for f in seq:
            frames.append((f.depth, f.labels == lab, f.joints[side] * 1000.0, bool(f.visible[side])))
        out.append(frames)
    return out


def run_variant(est, seqs) -> dict:
    """Fit every frame of ``seqs`` with ``est`` (a PSOEstimator or the network's estimator: the
    same interface), reset between sequences."""
    cpu, wall, tips, joints, per_seq, scales = [], [], [], [], [], []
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
        scales.append(est.scale("left") if hasattr(est, "scale") else float("nan"))
        tips += seq_tips
    return {"cpu_ms": 1e3 * float(np.median(cpu)), "wall_ms": 1e3 * float(np.median(wall)),
            "tip_cm": per_seq, "scale": scales, "joint_mm": float(np.mean(joints)) if joints else float("nan"),
            "fitted": len(joints), "frames": sum(len(f) for f in seqs)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=3)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--threads", type=int, default=1, help="threads per penalty evaluation (1 or 2)")
    ap.add_argument("--first-seed", type=int, default=100, help="seed of the first sequence")
    ap.add_argument("--markdown", action="store_true", help="also print the Table 2-style report as markdown")
    ap.add_argument("--network", default=str(SHIPPED_POSE),
                    help="pose checkpoint run on the same frames beside the fit ('' to skip; default: the shipped one)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    seqs = render_sequences(args.sequences, args.frames, "left", args.first_seed)
    print(f"rendered {args.sequences} x {args.frames} frames in {time.perf_counter() - t0:.0f} s")
    print(f"{'variant':14s} {'cpu ms':>7s} {'wall ms':>8s} {'joint mm':>9s}  fingertip cm per sequence  (fitted/frames)")
    rows = []
    for name in args.variants.split(","):
        cfg = VARIANTS[name]
        if args.threads != 1:
            cfg = dataclasses.replace(cfg, threads=args.threads)
        rows.append((name, run_variant(PSOEstimator(cfg), seqs)))
        report(name, rows[-1][1])
    network = None
    if args.network and Path(args.network).is_file():
        from hpe_train.infer.pose import NetworkPoseEstimator

        network = Path(args.network)
        rows.append((f"network: {network.name}", run_variant(NetworkPoseEstimator(network, threads=1), seqs)))
        report(rows[-1][0], rows[-1][1])
    if args.markdown:
        print(markdown(rows, args.first_seed, network))


def report(name: str, r: dict) -> None:
    tips = "  ".join(f"{v:5.2f}" for v in r["tip_cm"])
    print(f"{name:14s} {r['cpu_ms']:7.1f} {r['wall_ms']:8.1f} {r['joint_mm']:9.1f}  {tips}  ({r['fitted']}/{r['frames']})",
          flush=True)


def markdown(rows, first_seed: int, network: Path | None) -> str:
    """The Table 2-style report: per variant CPU / wall ms, mean joint error, fingertip error
    per sequence, estimated vs true scale; the network's row when a checkpoint is given."""
    seeds = " / ".join(str(first_seed + i) for i in range(len(TRUE_SCALES)))
    out = [f"| variant | CPU ms/frame | wall ms/frame | mean joint error mm | fingertip error cm, seq {seeds} "
           f"| scale (true {' / '.join(f'{s:.2f}' for s in TRUE_SCALES)}) |", "|---|---|---|---|---|---|"]
    for name, r in rows:
        out.append(f"| `{name}` | {r['cpu_ms']:.0f} | {r['wall_ms']:.0f} | {r['joint_mm']:.1f} | "
                   + " / ".join(f"{v:.2f}" for v in r["tip_cm"]) + " | "
                   + " / ".join(f"{v:.2f}" for v in r["scale"]) + " |")
    if network is None:
        out += ["", "The pose network on the same frames: skipped, no pose checkpoint (--network)."]
    return "\n".join(out)


if __name__ == "__main__":
    main()
