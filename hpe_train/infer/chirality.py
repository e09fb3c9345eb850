"""Does a HandSeg's left/right come from the hand or from where it sits in the image?

For every ground-truth hand (>= ``min_pixels`` labelled pixels) of the test shards, the side
the component vote gives most of its pixels (background ignored) is its predicted side. The
same frames are then mirrored left-right with the labels swapped (a mirrored left hand is a
right hand, now on the other side of the image). In the synthetic scenes the person's left
hand mostly appears on the image's right, so a network that learned position scores well on
the frames and badly on the mirrored ones; one that reads the hand scores the same on both.

    python -m hpe_train.infer.chirality CHECKPOINT SHARDS... [--max-frames 200]
"""

from __future__ import annotations

import json
import sys

import numpy as np

from hpe_train.seg.augment import swap_hands


def hand_sides(pred: np.ndarray, gt: np.ndarray, min_pixels: int) -> list[tuple[int, int]]:
    """(true side, predicted side or 0 for none) per ground-truth hand with enough pixels."""
    out = []
    for side in (1, 2):
        m = gt == side
        if m.sum() < min_pixels:
            continue
        counts = np.bincount(pred[m], minlength=3)
        out.append((side, int(np.argmax(counts[1:]) + 1) if counts[1:].sum() else 0))
    return out


def chirality(checkpoint, shards, max_frames: int = 200, min_pixels: int = 200) -> dict:
    """{"frames": accuracy dict, "mirrored": accuracy dict}: hands, correct side, wrong side, missed."""
    from glovelabel.shards import find_shards, open_shard
    from hpe_train.infer.seg import HandSegPredictor

    seg = HandSegPredictor(checkpoint)
    paths = find_shards(shards)
    refs = [(p, i) for p in paths for i in range(open_shard(p).n_frames)]
    step = max(1, len(refs) // max_frames)
    res = {k: {"hands": 0, "correct": 0, "wrong_side": 0, "missed": 0} for k in ("frames", "mirrored")}
    opened = {}
    for p, i in refs[::step][:max_frames]:
        s = opened.setdefault(p, open_shard(p))
        depth, lab = s.depth(i), s.labels(i)
        for key, (d, g) in (("frames", (depth, lab)), ("mirrored", (depth[:, ::-1].copy(), swap_hands(lab[:, ::-1])))):
            for true, pred in hand_sides(seg.predict(d), g, min_pixels):
                r = res[key]
                r["hands"] += 1
                r["correct" if pred == true else ("missed" if pred == 0 else "wrong_side")] += 1
    for r in res.values():
        r["accuracy"] = round(r["correct"] / max(r["hands"], 1), 4)
    return res


def main(argv: list[str]) -> int:
    import argparse

    from glovelabel.cliutil import print_error
    from glovelabel.errors import GloveLabelError

    ap = argparse.ArgumentParser(prog="python -m hpe_train.infer.chirality")
    ap.add_argument("checkpoint")
    ap.add_argument("shards", nargs="+")
    ap.add_argument("--max-frames", type=int, default=200)
    a = ap.parse_args(argv)
    try:
        print(json.dumps(chirality(a.checkpoint, a.shards, a.max_frames)))
    except GloveLabelError as e:
        print_error(str(e))
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
