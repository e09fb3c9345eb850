"""End-to-end `glovelabel ingest` speed on a 640x480 synthetic recording, against decode alone.

Renders `--base` frames with the synthetic generator (glovelabel.synth, scene `easy`), then
writes a `--frames`-frame recording in the same container layout by cycling through them
(rendering hundreds of frames would take minutes). In the same run it times:
  decode    glovelabel.readers decode_only(): demux, decode, registration (the floor)
  label     Labeller.label on decoded frames alone (ms/frame, one thread)
  write     ShardWriter.append alone (JPEG colour + lzf depth/labels; ms/frame)
  serial    ingest(threads=False): decode, label, write on one thread
  threads   ingest(): decode, label, write on three threads (the default)
  no-colour the same without storing colour (--color-format none), and no-col,raw also
            without lzf compression: how much of the cost is the shard writer's
  process   decode + write in this process, labelling in a 1-worker process pool (the
            alternative to threads: frames are pickled both ways)
and prints frames/s for each plus the ratios ingest/decode (target >= 0.5) and the absolute
target (>= 150 frames/s on the 2-core dev machine). Ingest timings include opening the
recording, the automatic colour proposal and hashing the source, as a user would see them.

    .venv/bin/python tools/bench/bench_ingest_speed.py [--frames 300] [--base 12] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import cv2  # noqa: E402

from glovelabel.ingest import IngestOptions, ingest  # noqa: E402
from glovelabel.readers import decode_only, open_recording  # noqa: E402

_MODEL = None


def make_recording(workdir: Path, n_frames: int, n_base: int) -> Path:
    """A 640x480 `n_frames` recording cycling through `n_base` rendered synthetic frames (cached)."""
    from glovelabel.synth.recording import encode_depth_mm, synthesize
    from glovelabel.synth.recording import create_recording as open_writer

    base = workdir / f"base-{n_base}.mov"
    if not base.exists():
        synthesize(base, n_base, seed=1, scene="easy", progress=False)  # seed 1: both gloves in view
    out = workdir / f"speed-{n_frames}-{n_base}.mov"
    if out.exists():
        return out
    with open_recording(base) as rec:
        frames = list(rec.frames())
        intr, fps = rec.intrinsics, int(rec.fps or 30)
    # ping-pong through the base frames so motion stays smooth (like a real recording)
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))
    with open_writer(out, intr, fps, "bench_ingest_speed") as (w, _):
        for i in range(n_frames):
            f = frames[order[i % len(order)]]
            w.write(f.color, encode_depth_mm(f.depth))
    return out


def _init(model):
    global _MODEL
    cv2.setNumThreads(1)
    from glovelabel.label import Labeller

    _MODEL = Labeller(model)


def _label(fr):
    return fr, _MODEL.label(fr.color, fr.depth)


def process_pipeline(path: Path, out: Path, model) -> float:
    """frames/s of decode + write here, labelling in one worker process (ordered imap)."""
    from glovelabel.shards import ShardMeta, ShardWriter

    t0 = time.perf_counter()
    with open_recording(path) as rec, mp.get_context("spawn").Pool(1, _init, (model,)) as pool:
        meta = ShardMeta("bench", "s", path.name, "-", rec.intrinsics)
        n = 0
        with ShardWriter(out, meta, overwrite=True) as w:
            for fr, lab in pool.imap(_label, rec.frames(), chunksize=4):
                w.append(fr.depth, lab, fr.color, fr.index, fr.timestamp)
                n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--base", type=int, default=12, help="rendered frames the recording cycles through")
    ap.add_argument("--workdir", type=Path, default=None, help="keep the recordings here (reused if present)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_ingest_speed_"))
    workdir = args.workdir or tmp
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        path = make_recording(workdir, args.frames, args.base)
        from glovelabel.label import Labeller
        from glovelabel.shards import ShardMeta, ShardWriter

        with open_recording(path) as rec:
            dec = decode_only(rec)
        with open_recording(path) as rec:
            frames = list(rec.frames(end=60))
            intr = rec.intrinsics
        res = ingest(path, IngestOptions(out_dir=str(tmp / "warm"), end=30), progress=False)  # warm caches
        model = res.model
        lab = Labeller(model)
        t0 = time.perf_counter()
        labels = [lab.label(f.color, f.depth) for f in frames]
        label_ms = (time.perf_counter() - t0) / len(frames) * 1e3
        t0 = time.perf_counter()
        with ShardWriter(tmp / "w.h5", ShardMeta("b", "s", "f", "-", intr), overwrite=True) as w:
            for f, lb in zip(frames, labels, strict=True):
                w.append(f.depth, lb, f.color, f.index, f.timestamp)
        write_ms = (time.perf_counter() - t0) / len(frames) * 1e3

        rows, loop, cpu = {}, {}, {}
        runs = (("serial", dict(threads=False)), ("threads", dict()),
                ("no-colour", dict(color_format="none")), ("no-col,raw", dict(color_format="none", compression="none")))
        for name, kw in runs:
            out = tmp / name
            shutil.rmtree(out, ignore_errors=True)
            c0 = time.process_time()
            r = ingest(path, IngestOptions(out_dir=str(out), **kw), progress=False)
            cpu[name] = (time.process_time() - c0) / r.n_written * 1e3
            rows[name] = r.fps
            loop[name] = r.loop_fps
            if name == "threads":
                setup = r.setup_seconds
        rows["process"] = process_pipeline(path, tmp / "proc.h5", model)

        print(f"recording: {path.name}, {dec.n_frames} frames 640x480 (cycling {args.base} rendered frames)")
        print(f"{'stage':<14} {'frames/s':>9} {'ms/frame':>9}  ratio to decode")
        print(f"{'decode':<14} {dec.fps:9.1f} {1e3 / dec.fps:9.2f}  1.00")
        print(f"{'label':<14} {1e3 / label_ms:9.1f} {label_ms:9.2f}  (labelling alone, one thread)")
        print(f"{'write':<14} {1e3 / write_ms:9.1f} {write_ms:9.2f}  (shard append alone)")
        for name, fps in rows.items():
            extra = f"  (frame loop alone {loop[name]:.1f} frames/s; CPU {cpu[name]:.2f} ms/frame)" \
                if name in loop else ""
            print(f"{'ingest-' + name:<14} {fps:9.1f} {1e3 / fps:9.2f}  {fps / dec.fps:.2f}{extra}")
        print(f"ingest setup (open, auto colour model over 150 frames, sha256): {setup:.2f} s")
        best = rows["threads"]
        print(f"ingest (threads, default) / decode-only = {best / dec.fps:.2f} (target >= 0.5); "
              f"{best:.0f} frames/s (target >= 150) -> {'OK' if best >= 150 and best / dec.fps >= 0.5 else 'BELOW'}")
        print(f"threads vs serial: {rows['threads'] / rows['serial']:.2f}x; "
              f"threads vs process pool: {rows['threads'] / rows['process']:.2f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
