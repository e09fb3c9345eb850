"""Benchmark the demo pipeline: end-to-end ms per 640x480 frame on CPU, batch 1, per stage,
PyTorch against ONNX Runtime in the same run, with their outputs compared.

Frames: the bundled sample (datasets/sample/sample.mov, 640x480 depth). Models: the shipped
ones (models/) unless --seg-model / --pose-model. Stages per frame: seg_pre (resize to the
network size + eq. (1)), seg_net (HandSeg), seg_post (component vote + upsampling to
640x480), pose (every detected hand: mask, robust CoM, crop, CrossInfoMobileNet, joints back to
mm; pose_net is the network's share of it). Medians over --frames frames after one warm-up
frame. The load average is printed: on a shared machine the absolute figures are inflated.
Usage:

    .venv/bin/python tools/bench/bench_demo.py [--frames 30] [--threads 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from hpe_train.infer.inputs import open_input
from hpe_train.infer.pipeline import SIDES
from hpe_train.infer.pose import NetworkPoseEstimator
from hpe_train.infer.seg import HandSegPredictor, upsample_labels
from hpe_train.infer.weights import default_model

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample" / "sample.mov"


def _ms(t0: float) -> float:
    return 1e3 * (time.perf_counter() - t0)


def run_backend(backend: str, frames, intr, seg_path, pose_path, threads: int) -> dict:
    """Per-stage medians (ms) and the outputs (labels, joints) of one backend."""
    seg = HandSegPredictor(seg_path, backend=backend, threads=threads)
    est = NetworkPoseEstimator(pose_path, backend=backend, threads=threads)
    rows, labels_out, joints_out = [], [], []
    for k, depth in enumerate([frames[0], *frames]):
        t = {}
        t0 = time.perf_counter()
        x = seg.network_input(depth)
        t["seg_pre"] = _ms(t0)
        t0 = time.perf_counter()
        logits = seg.runner(x[None, None])["out"][0]
        t["seg_net"] = _ms(t0)
        t0 = time.perf_counter()
        lab = upsample_labels(seg.postprocess(logits), depth.shape)
        t["seg_post"] = _ms(t0)
        t0 = time.perf_counter()
        joints, net = {}, 0.0
        for c, side in SIDES.items():
            if (lab == c).sum() >= 100:
                e = est.estimate(depth, lab == c, intr, side)
                if e.failure is None:
                    joints[side] = e.joints_mm
                    t1 = time.perf_counter()
                    est.runner(est.last_crop[None, None])
                    net += _ms(t1)
        t["pose"] = _ms(t0) - net  # the timing call above ran the network a second time
        t["pose_net"] = net
        t["total"] = t["seg_pre"] + t["seg_net"] + t["seg_post"] + t["pose"]
        if k:  # frame 0 is the warm-up
            rows.append(t)
            labels_out.append(lab)
            joints_out.append(joints)
    med = {s: round(statistics.median(r[s] for r in rows), 2) for s in rows[0]}
    return {"ms": med, "hands_per_frame": sum(len(j) for j in joints_out) / len(rows),
            "labels": labels_out, "joints": joints_out}


def compare(a: dict, b: dict) -> dict:
    """Label agreement and the largest joint difference (mm) between two backends' outputs."""
    agree = float(np.mean([np.mean(x == y) for x, y in zip(a["labels"], b["labels"], strict=True)]))
    diffs = [np.abs(ja[s] - jb[s]).max() for ja, jb in zip(a["joints"], b["joints"], strict=True)
             for s in ja if s in jb]
    return {"label_agreement": round(agree, 6), "max_joint_diff_mm": round(float(max(diffs, default=0.0)), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seg-model")
    ap.add_argument("--pose-model")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    src = open_input(SAMPLE)
    frames = []
    for f in src.frames():
        frames.append(f.depth_m)
        if len(frames) >= a.frames:
            break
    seg_path = a.seg_model or default_model("seg")
    pose_path = a.pose_model or default_model("pose")
    load = os.getloadavg()[0]
    res = {b: run_backend(b, frames, src.intrinsics, seg_path, pose_path, a.threads) for b in ("torch", "onnx")}
    out = {"frames": len(frames), "size": f"{frames[0].shape[1]}x{frames[0].shape[0]}", "threads": a.threads,
           "load_average_1min": round(load, 2), "cpus": os.cpu_count(),
           **{b: {"ms": r["ms"], "hands_per_frame": r["hands_per_frame"]} for b, r in res.items()},
           "onnx_vs_torch": compare(res["torch"], res["onnx"])}
    if a.json:
        print(json.dumps(out))
        return
    print(f"demo pipeline, {out['frames']} frames {out['size']} of {SAMPLE.name}, batch 1, {a.threads} thread(s), "
          f"load average {load:.2f} on {out['cpus']} CPUs (shared machine: absolute ms inflated)")
    stages = list(res["torch"]["ms"])
    print(f"{'stage (ms/frame)':<18}" + "".join(f"{s:>10}" for s in stages))
    for b in ("torch", "onnx"):
        print(f"{b:<18}" + "".join(f"{res[b]['ms'][s]:>10.2f}" for s in stages))
    ratio = res["torch"]["ms"]["total"] / max(res["onnx"]["ms"]["total"], 1e-9)
    print(f"end to end: torch {res['torch']['ms']['total']:.1f} ms, onnx {res['onnx']['ms']['total']:.1f} ms "
          f"({ratio:.2f}x); hands/frame {res['torch']['hands_per_frame']:.2f}")
    print(f"onnx vs torch: labels agree on {out['onnx_vs_torch']['label_agreement']:.4%} of pixels, "
          f"joints differ by at most {out['onnx_vs_torch']['max_joint_diff_mm']:.3f} mm")


if __name__ == "__main__":
    main()
