"""Score a demo's ``joints.jsonl`` against a synthetic recording's ground truth (``.gt.h5``).

For every frame and hand side visible in the ground truth: was a hand of that side found
(detection rate), and if so the mean joint error (mm, 21 joints, camera space) and the
centroid-aligned one (both joint sets moved to their own mean first: the articulation and
orientation error without the CoM's). Frames are matched by the ``frame`` index. Also the mean
error of the "mean pose" baseline: the average ground-truth pose of that side (centroid
aligned) placed at each frame's true centroid, so the centroid-aligned figure has a yardstick.

    python -m hpe_train.infer.score OUT/joints.jsonl REC.gt.h5 [--json]
"""

from __future__ import annotations

import json
import sys

import numpy as np

from glovelabel.errors import InputError
from hpe_train.infer.jsonl import read_jsonl


def load_gt(path) -> dict:
    """{"left": (N, 21, 3) mm with NaN where hidden, "right": ...} from a ``.gt.h5``."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return {s: f[f"joints_{s}"][:].astype(np.float64) * 1000.0 for s in ("left", "right")}
    except (OSError, KeyError) as e:
        raise InputError(path, f"not a glovelabel synth ground-truth file ({e})") from None


def score(jsonl_path, gt_path) -> dict:
    """Per side and overall: frames with the hand visible, found, mean / median joint error
    (mm), centroid-aligned error and the mean-pose baseline's centroid-aligned error."""
    recs = read_jsonl(jsonl_path)
    gt = load_gt(gt_path)
    out = {}
    for side in ("left", "right"):
        g = gt[side]
        ok = np.isfinite(g).all(axis=(1, 2))
        mean_pose = (g[ok] - g[ok].mean(axis=1, keepdims=True)).mean(axis=0) if ok.any() else None
        err, aligned, base, visible, found = [], [], [], 0, 0
        for r in recs:
            i = r["frame"]
            if i >= len(g) or not ok[i]:
                continue
            visible += 1
            hand = next((h for h in r["hands"] if h["hand"] == side), None)
            if hand is None:
                continue
            found += 1
            p = np.asarray(hand["joints_mm"])
            err.append(np.linalg.norm(p - g[i], axis=1).mean())
            pc, gc = p - p.mean(0), g[i] - g[i].mean(0)
            aligned.append(np.linalg.norm(pc - gc, axis=1).mean())
            base.append(np.linalg.norm(mean_pose - gc, axis=1).mean())
        out[side] = {"visible_frames": visible, "found": found,
                     "detection_rate": round(found / visible, 4) if visible else None,
                     "mean_joint_error_mm": _r(np.mean(err)) if err else None,
                     "median_joint_error_mm": _r(np.median(err)) if err else None,
                     "centroid_aligned_error_mm": _r(np.mean(aligned)) if aligned else None,
                     "mean_pose_baseline_aligned_mm": _r(np.mean(base)) if base else None}
    return out


def _r(v) -> float:
    return round(float(v), 2)


def main(argv: list[str]) -> int:
    from glovelabel.cliutil import print_error
    from glovelabel.errors import GloveLabelError

    if len(argv) not in (2, 3):
        print_error("usage: python -m hpe_train.infer.score OUT/joints.jsonl REC.gt.h5 [--json]")
        return 2
    try:
        s = score(argv[0], argv[1])
    except GloveLabelError as e:
        print_error(str(e))
        return 2
    if "--json" in argv[2:]:
        print(json.dumps(s))
        return 0
    print("| hand | visible frames | found | mean joint error (mm) | centroid-aligned (mm) | mean-pose baseline, aligned (mm) |")
    print("|---|---:|---:|---:|---:|---:|")
    for side, v in s.items():
        print(f"| {side} | {v['visible_frames']} | {v['found']} | {v['mean_joint_error_mm']} | "
              f"{v['centroid_aligned_error_mm']} | {v['mean_pose_baseline_aligned_mm']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
