"""Depth statistics for the sim-to-real comparison (docs/demo.md, "Sim-to-real").

``depth_stats(depth_m)`` measures what separates sensors: the invalid fraction, how much of
the depth-edge band is invalid (holes at edges), flying pixels (valid edge pixels whose depth
is neither the near nor the far surface), the noise on smooth surfaces (median absolute
deviation from the 4-neighbour mean, in mm, scaled to 1 m by 1/z^2 as SL noise grows) and the
depth step at ~1 m (smallest common non-zero difference between neighbours, mm).

    python -m hpe_train.infer.depthstats INPUT... [--frames 3] [--synthetic 2]

prints one JSON line per input (means over its first frames) and, with ``--synthetic N``, the
same for N frames of each renderer sensor (the ``easy`` preset's structured light and the
shipped seg data's SL and ToF kinds, :func:`hpe_train.seg.synthdata.random_sensor`).
"""

from __future__ import annotations

import json
import sys

import numpy as np

EDGE_JUMP_M = 0.05


def depth_stats(depth_m: np.ndarray) -> dict:
    """Statistics of one HxW depth frame (metres, NaN or 0 invalid); see the module doc."""
    import cv2

    d = np.asarray(depth_m, np.float32)
    valid = np.isfinite(d) & (d > 0)
    k = np.ones((3, 3), np.uint8)
    # Finite sentinels: OpenCV pads erode / dilate with FLT_MAX / -FLT_MAX at the border.
    near = cv2.erode(np.where(valid, d, np.float32(1e6)), k)
    far = cv2.dilate(np.where(valid, d, np.float32(-1e6)), k)
    both = (near < 1e5) & (far > -1e5)
    span = np.zeros_like(d)
    span[both] = far[both] - near[both]
    edge = span > EDGE_JUMP_M
    band = cv2.dilate(edge.astype(np.uint8), k).astype(bool)
    mid = valid & edge & (d - near > 0.01) & (far - d > 0.01)
    smooth = valid & ~band & (span < 0.02)
    nb = (np.roll(d, 1, 0) + np.roll(d, -1, 0) + np.roll(d, 1, 1) + np.roll(d, -1, 1)) / 4
    dev = np.abs(d - nb)[smooth] * 1000.0 / np.maximum(d[smooth], 0.1) ** 2
    dev = dev[np.isfinite(dev)]  # a neighbour without depth
    at1m = valid & (d > 0.9) & (d < 1.1) & np.roll(valid, 1, 1)
    diffs = np.abs(d - np.roll(d, 1, 1))[at1m] * 1000.0
    diffs = diffs[(diffs > 0.05) & (diffs < 30)]
    return {
        "invalid_frac": float(1 - valid.mean()),
        "edge_band_invalid_frac": float((~valid[band]).mean()) if band.any() else float("nan"),
        "flying_frac_of_edges": float(mid.sum() / max(int((valid & edge).sum()), 1)),
        "noise_mm_at_1m": float(np.median(dev)) if dev.size else float("nan"),
        "step_mm_at_1m": float(np.percentile(diffs, 10)) if diffs.size > 20 else float("nan"),
    }


def mean_stats(frames) -> dict:
    """Mean of :func:`depth_stats` over depth frames (NaN-aware)."""
    rows = [depth_stats(f) for f in frames]
    return {k: round(float(np.nanmean([r[k] for r in rows])), 4) for k in rows[0]} | {"frames": len(rows)}


def _synthetic(n: int) -> dict:
    from dataclasses import replace

    from glovelabel.synth.scene import SyntheticSequence, get_preset
    from hpe_train.seg.synthdata import random_sensor

    base = get_preset("easy")
    out = {"renderer easy (SL default)": base}
    for want_tof, name in ((False, "shipped seg data, SL kind"), (True, "shipped seg data, ToF kind")):
        for s in range(100):
            m = random_sensor(np.random.default_rng([s, 77]), base.sensor)
            if m.shadow != want_tof:
                out[name] = replace(base, sensor=m)
                break
    res = {}
    for name, preset in out.items():
        seq = SyntheticSequence(preset, 4242, max(n, 1))
        res[name] = mean_stats([seq.frame(i).depth for i in range(n)])
    return res


def main(argv: list[str]) -> int:
    import argparse

    from glovelabel.cliutil import print_error
    from glovelabel.errors import GloveLabelError
    from hpe_train.infer.inputs import open_input

    ap = argparse.ArgumentParser(prog="python -m hpe_train.infer.depthstats")
    ap.add_argument("inputs", nargs="*")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--synthetic", type=int, default=0)
    ap.add_argument("--depth-scale", type=float)
    ap.add_argument("--intrinsics", help="fx,fy,cx,cy for inputs without calibration")
    a = ap.parse_args(argv)
    try:
        for p in a.inputs:
            src = open_input(p, a.depth_scale, a.intrinsics)
            frames = []
            for f in src.frames():
                frames.append(f.depth_m)
                if len(frames) >= a.frames:
                    break
            src.close()
            print(json.dumps({"input": p, **mean_stats(frames)}))
    except GloveLabelError as e:
        print_error(str(e))
        return 2
    if a.synthetic:
        for name, s in _synthetic(a.synthetic).items():
            print(json.dumps({"input": name, **s}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
