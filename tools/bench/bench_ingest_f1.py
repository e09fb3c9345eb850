"""Auto-label F1 against synthetic ground truth, per scene, seeding method and labelling option.

For each scene preset (easy, hard, and with `--scenes stress` or `all` the stress scenes of
glovelabel.synth.stress: exposure-up/-down, flicker, lookalike-static/-moving, skin-glove,
sleeves) it renders `--frames` frames with the synthetic generator
(`glovelabel.synth.recording.synthesize`, cached in `--workdir`), reads them back through
the readers (so colour is H.264-decoded like any real recording), and labels them with
  seeding  auto: `glovelabel ingest`'s automatic proposal (no user input)
           rect: GrabCut in rectangles = ground-truth bounding boxes (+10 px) at three seed
                 frames 5 apart where both hands show (0, 5, 10 if in view; what a user would draw)
  options  §3.2 exactly (none), each refinement alone (depth, temporal, adapt, grabcut),
           and the shipped defaults (see glovelabel.label.LabelParams).
F1 per hand comes from one global pixel confusion matrix over all frames (§3.4), ground
truth `labels` from OUT.gt.h5. A last row per scene runs the real `ingest()` end to end
(default options, auto seeding) and scores the shards it wrote. Targets: >= 0.95 per hand
on easy (auto and rect); >= 0.97 on every stress scene. The last table gives, per scene and
seeding, the shipped defaults' F1 per hand (mean and min over the seeds).

    .venv/bin/python tools/bench/bench_ingest_f1.py [--frames 60] [--scenes easy,hard|stress|all]
                                                    [--seed 1 --seeds 1] [--options none,defaults]
                                                    [--workdir DIR] [--no-grabcut] [--no-ingest]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from glovelabel.colour import seed_from_rectangles  # noqa: E402
from glovelabel.errors import InputError  # noqa: E402
from glovelabel.ingest import IngestOptions, SeedSpec, build_model, ingest  # noqa: E402
from glovelabel.label import Labeller, LabelParams, confusion, f1_scores  # noqa: E402
from glovelabel.readers import open_recording  # noqa: E402
from glovelabel.shards import open_shard  # noqa: E402

OPTIONS = {
    "none": LabelParams(refine="none", adapt=False, colour="box"),  # §3.2 exactly
    "box": LabelParams(colour="box"),  # the defaults before issue 17 (the seeded HSV box)
    "depth": LabelParams(refine="depth", adapt=False),
    "temporal": LabelParams(refine="none", adapt=False, temporal=True),
    "adapt": LabelParams(refine="none", adapt=True),
    "grabcut": LabelParams(refine="grabcut", adapt=False),
    "depth+adapt": LabelParams(refine="depth", adapt=True),
    "defaults": LabelParams(),  # depth snapping
}


def seed_frames(gt: np.ndarray, n: int = 3, gap: int = 5, min_px: int = 500) -> list[int]:
    """The first ``n`` frames, ``gap`` apart, where both hands show >= ``min_px`` pixels
    (frames 0, 5, 10 when the hands are in view from the start; a user would do the same)."""
    out: list[int] = []
    for i in range(len(gt)):
        if (not out or i - out[-1] >= gap) and min((gt[i] == 1).sum(), (gt[i] == 2).sum()) >= min_px:
            out.append(i)
        if len(out) == n:
            break
    if not out:
        raise SystemExit("no frame shows both hands; choose another --seed")
    return out


def gt_rect(labels: np.ndarray, value: int, pad: int = 10) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(labels == value)
    x0, y0 = max(0, int(xs.min()) - pad), max(0, int(ys.min()) - pad)
    return x0, y0, int(xs.max()) + pad - x0, int(ys.max()) + pad - y0


def scene_names(text: str) -> list[str]:
    """The scenes of ``--scenes``: names, or ``stress`` (the stress scenes) / ``all`` (easy, hard, stress)."""
    out: list[str] = []
    for name in text.split(","):
        if name in ("stress", "all"):
            from glovelabel.synth.scene import STRESS_SCENES

            out += [*(["easy", "hard"] if name == "all" else []), *STRESS_SCENES]
        else:
            out.append(name)
    return out


def score(model, params: LabelParams, frames, gt) -> tuple[np.ndarray, float]:
    if model is None:  # the proposal found no two gloves: nothing labelled
        return np.zeros(3), 0.0
    lab = Labeller(model, params)
    conf = np.zeros((3, 3), np.int64)
    t0 = time.perf_counter()
    for f, g in zip(frames, gt, strict=True):
        conf += confusion(lab.label(f.color, f.depth), g)
    return f1_scores(conf), (time.perf_counter() - t0) / len(frames) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--scenes", default="easy,hard")
    ap.add_argument("--seed", type=int, default=1, help="first synthetic seed")
    ap.add_argument("--seeds", type=int, default=1, help="number of seeds per scene (seed, seed+1, ...)")
    ap.add_argument("--workdir", type=Path, default=None, help="keep rendered recordings here (reused)")
    ap.add_argument("--no-grabcut", action="store_true", help="skip the slow GrabCut refinement row")
    ap.add_argument("--no-ingest", action="store_true", help="skip the end-to-end ingest() row")
    ap.add_argument("--options", default=",".join(OPTIONS), help=f"labelling options to run ({', '.join(OPTIONS)})")
    args = ap.parse_args()
    options = {k: OPTIONS[k] for k in args.options.split(",")}
    tmp = Path(tempfile.mkdtemp(prefix="bench_ingest_f1_"))
    workdir = args.workdir or tmp
    workdir.mkdir(parents=True, exist_ok=True)
    from glovelabel.synth.recording import synthesize

    print(f"{'scene':<16} {'seed':>4} {'seeding':<5} {'option':<12} {'F1 left':>8} {'F1 right':>9} {'ms/frame':>9}")
    summary: dict[tuple[str, str, str], list[np.ndarray]] = {}
    try:
        for scene in scene_names(args.scenes):
            for seed in range(args.seed, args.seed + args.seeds):
                path = workdir / f"f1-{scene}-{seed}-{args.frames}.mov"
                if not path.exists():
                    synthesize(path, args.frames, seed, scene, progress=False)
                with h5py.File(path.with_suffix(".gt.h5"), "r") as f:
                    gt = f["labels"][:]
                with open_recording(path) as rec:
                    frames = list(rec.frames())
                    try:
                        auto = build_model(path, rec, SeedSpec(), LabelParams(), lambda s: None)
                    except InputError as e:
                        print(f"{scene:<16} {seed:4d} auto  proposal failed: {e}")
                        auto = None
                sf = seed_frames(gt)
                rect = seed_from_rectangles([frames[i].color for i in sf], [gt_rect(gt[i], 1) for i in sf],
                                            [gt_rect(gt[i], 2) for i in sf], [frames[i].depth for i in sf])
                for seeding, model in (("auto", auto), ("rect", rect)):
                    for name, params in options.items():
                        if name == "grabcut" and args.no_grabcut:
                            continue
                        f1, ms = score(model, params, frames, gt)
                        summary.setdefault((scene, seeding, name), []).append(f1[1:])
                        print(f"{scene:<16} {seed:4d} {seeding:<5} {name:<12} {f1[1]:8.4f} {f1[2]:9.4f} {ms:9.2f}",
                              flush=True)
                if args.no_ingest:
                    continue
                out = tmp / f"shards-{scene}-{seed}"
                res = ingest(path, IngestOptions(out_dir=str(out)), progress=False)
                conf = np.zeros((3, 3), np.int64)
                for p in res.shards:
                    with open_shard(p) as sh:
                        for i in range(len(sh)):
                            conf += confusion(sh.labels(i), gt[sh.source_index[i]])
                f1 = f1_scores(conf)
                print(f"{scene:<16} {seed:4d} {'auto':<5} {'ingest()':<12} {f1[1]:8.4f} {f1[2]:9.4f} "
                      f"{1e3 / res.fps:9.2f}", flush=True)
        print(f"\nover {args.seeds} seed(s): F1 mean (min) per hand; target >= 0.97 on stress, >= 0.98 on easy")
        for (scene, seeding, name), v in summary.items():
            v = np.array(v)
            low = float(np.nanmin(v))
            print(f"{scene:<16} {seeding:<5} {name:<12} left {v[:, 0].mean():.4f} ({v[:, 0].min():.4f})  "
                  f"right {v[:, 1].mean():.4f} ({v[:, 1].min():.4f})  {'OK' if low >= 0.97 else 'BELOW'}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
