"""End-to-end `glovelabel ingest` speed on 640x480 synthetic recordings, against decode alone.

Renders `--base` frames with the synthetic generator (glovelabel.synth, `--scene`, default easy), then
writes recordings of each `--frames` length (default 300 and 1800: 10 s and 60 s at 30 fps)
in the same container layout by cycling through them (rendering thousands of frames would
take many minutes); `--format r3d` converts them to Record3D files (JPEG + LZFSE), `--format
folder` to frame folders (PNG colour + 16-bit PNG depth). Once per run it times, on one thread:
  label     Labeller.label on decoded frames alone (CPU and wall ms/frame); for decoders that
            give I420 planes also gated by them, as ingest runs it, and the gate's build time
  write     ShardWriter.append alone (JPEG colour + deflate depth/labels)
then, per length, `--repeat` interleaved rounds of (so each row sees the same machine load):
  decode    open + glovelabel.readers decode_only(): demux, decode, registration, the frames
            as the reader API gives them (RGB, depth in metres); the floor
  threads   ingest(): decode + write on the calling thread, label + encode on a pool (the default)
  serial    ingest(threads=False): one Python thread (FFmpeg and OpenCV still thread)
  lzf       ingest(compression="lzf"): the previous default filter, through h5py (baseline)
  no-colour ingest(color_format="none"): without the JPEG for review
and once, on the first length:
  process   decode + write in this process, labelling in a 1-worker process pool (the
            alternative to threads: frames are pickled both ways)
For each it prints the median frames/s (range over rounds), end to end (opening, automatic
colour model, hashing included, as a user sees it) and for the frame loop alone, the CPU time
per frame of the frame loop (all threads; process CPU after the first frame is written), and
the ratio to decode-only; then the targets: end to end >= 150 frames/s and >= 0.5 x decode-only.
Ingest's setup (~0.1-0.2 s) weighs on a 10 s recording and much less on a 60 s one.
Machine load (1-minute load average) is printed before and after: wall figures on a shared
machine move with it, CPU ms/frame much less.

    .venv/bin/python tools/bench/bench_ingest_speed.py [--frames 300,1800] [--base 12] [--scene easy|hard]
                                                       [--format mov|r3d|folder] [--repeat 3] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import cv2  # noqa: E402

from glovelabel.ingest import IngestOptions, ingest  # noqa: E402
from glovelabel.readers import decode_only, open_recording  # noqa: E402

_MODEL = None


def make_r3d(mov: Path) -> Path:
    """The frames of ``mov`` as a Record3D .r3d (TrueDepth-like: 640x480 JPEG colour at quality
    90, 640x480 float32 depth in metres, LZFSE; cached)."""
    import json
    import zipfile

    import liblzfse
    import numpy as np

    out = mov.with_suffix(".r3d")
    if out.exists():
        return out
    with open_recording(mov) as rec:
        intr = rec.intrinsics
        tmp = out.with_suffix(".r3d.partial")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as z:
            n = 0
            for f in rec.frames():
                ok, jpg = cv2.imencode(".jpg", f.color[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
                z.writestr(f"rgbd/{f.index}.jpg", jpg.tobytes())
                z.writestr(f"rgbd/{f.index}.depth", liblzfse.compress(np.nan_to_num(f.depth).tobytes()))
                n += 1
            K = [intr.fx, 0, 0, 0, intr.fy, 0, intr.cx, intr.cy, 1]  # column-major, as Record3D writes it
            z.writestr("metadata", json.dumps({"w": intr.width, "h": intr.height, "dw": intr.width,
                                               "dh": intr.height, "fps": 30, "K": K,
                                               "frameTimestamps": [i / 30 for i in range(n)]}))
    tmp.rename(out)
    return out


def make_folder(mov: Path) -> Path:
    """The frames of ``mov`` as a frame folder (``rgb/NNNNNN.png`` 8-bit colour, ``depth/NNNNNN.png``
    16-bit millimetres, ``intrinsics.json``, like an exported RealSense or Open3D capture; cached)."""
    import json

    from glovelabel.synth.recording import encode_depth_mm

    out = mov.with_suffix(".frames")
    if (out / "intrinsics.json").exists():
        return out
    shutil.rmtree(out, ignore_errors=True)
    (out / "rgb").mkdir(parents=True)
    (out / "depth").mkdir()
    with open_recording(mov) as rec:
        intr = rec.intrinsics
        for f in rec.frames():
            cv2.imwrite(str(out / "rgb" / f"{f.index:06d}.png"), f.color[:, :, ::-1])
            cv2.imwrite(str(out / "depth" / f"{f.index:06d}.png"), encode_depth_mm(f.depth))
    (out / "intrinsics.json").write_text(json.dumps({"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                                                     "width": intr.width, "height": intr.height,
                                                     "depth_scale": 1000}))
    return out


def make_recording(workdir: Path, n_frames: int, n_base: int, scene: str = "easy") -> Path:
    """A 640x480 `n_frames` recording cycling through `n_base` rendered synthetic frames (cached)."""
    from glovelabel.synth.recording import encode_depth_mm, synthesize
    from glovelabel.synth.recording import create_recording as open_writer

    tag = "" if scene == "easy" else f"{scene}-"  # (easy keeps the names of earlier runs' caches)
    base = workdir / f"base-{tag}{n_base}.mov"
    if not base.exists():
        # seed 1 (easy) / 2 (hard): both gloves in view from the first frame
        synthesize(base, n_base, seed=1 if scene == "easy" else 2, scene=scene, progress=False)
    out = workdir / f"speed-{tag}{n_frames}-{n_base}.mov"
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


def _ingest_row(path: Path, out: Path, **kw) -> tuple[float, float, float]:
    """(end-to-end frames/s, frame-loop frames/s, frame-loop CPU ms/frame) of one ingest run."""
    shutil.rmtree(out, ignore_errors=True)
    first = []

    def on_frame(n, _idx):
        if n == 1:
            first.append(time.process_time())

    r = ingest(path, IngestOptions(out_dir=str(out), **kw), progress=False, on_frame=on_frame)
    cpu_ms = (time.process_time() - first[0]) / max(1, r.n_written - 1) * 1e3
    return r.fps, r.loop_fps, cpu_ms


def _fmt(vals: list[float]) -> str:
    med = statistics.median(vals)
    return f"{med:7.1f} ({min(vals):.0f}-{max(vals):.0f})" if len(vals) > 1 else f"{med:7.1f}"


def _decode_row(path: Path) -> tuple[float, float, float]:
    """(end-to-end frames/s including opening the file, frame-loop frames/s, CPU ms/frame)."""
    t0 = time.perf_counter()
    with open_recording(path) as rec:
        c0 = time.process_time()
        d = decode_only(rec)
        cpu = (time.process_time() - c0) / d.n_frames * 1e3
    return d.n_frames / (time.perf_counter() - t0), d.fps, cpu


def bench_length(path: Path, n_frames: int, repeat: int, tmp: Path, model, with_process: bool) -> None:
    runs = (("threads", dict()), ("serial", dict(threads=False)), ("lzf", dict(compression="lzf")),
            ("no-colour", dict(color_format="none")))
    dec_e2e: list[float] = []
    dec: list[float] = []
    dec_cpu: list[float] = []
    e2e: dict[str, list[float]] = {n: [] for n, _ in runs}
    loop: dict[str, list[float]] = {n: [] for n, _ in runs}
    cpu: dict[str, list[float]] = {n: [] for n, _ in runs}
    setup = []
    load0 = os.getloadavg()[0]
    for _ in range(repeat):
        a, b, c = _decode_row(path)
        dec_e2e.append(a)
        dec.append(b)
        dec_cpu.append(c)
        for name, kw in runs:
            fps, lfps, c = _ingest_row(path, tmp / name, **kw)
            e2e[name].append(fps)
            loop[name].append(lfps)
            cpu[name].append(c)
        setup.append(n_frames / e2e["threads"][-1] - n_frames / loop["threads"][-1])
    proc = process_pipeline(path, tmp / "proc.h5", model) if with_process else None
    load1 = os.getloadavg()[0]

    dmed, dloop = statistics.median(dec_e2e), statistics.median(dec)
    print(f"\nrecording: {path.name}, {n_frames} frames 640x480 ({n_frames / 30:.0f} s at 30 fps); {repeat} "
          f"round(s), median (range); load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} CPUs")
    print(f"{'row':<16} {'end-to-end fps':>20} {'frame loop fps':>20} {'CPU ms/frame':>13}  e2e/decode")
    print(f"{'decode-only':<16} {_fmt(dec_e2e):>20} {_fmt(dec):>20} {statistics.median(dec_cpu):13.2f}  1.00")
    for name, _ in runs:
        print(f"{'ingest-' + name:<16} {_fmt(e2e[name]):>20} {_fmt(loop[name]):>20} "
              f"{statistics.median(cpu[name]):13.2f}  {statistics.median(e2e[name]) / dmed:.2f}"
              f"  (loop/decode loop {statistics.median(loop[name]) / dloop:.2f})")
    if proc is not None:
        print(f"{'ingest-process':<16} {proc:>20.1f}")
    print(f"ingest setup (open, keyframe scan, auto colour model from 8 frames; the hash runs beside it): "
          f"{statistics.median(setup):.2f} s")
    best = statistics.median(e2e["threads"])
    ratio = best / dmed
    print(f"ingest (default) end to end: {best:.0f} frames/s (target >= 150), {ratio:.2f} x decode-only end to "
          f"end (target >= 0.5) -> {'OK' if best >= 150 and ratio >= 0.5 else 'BELOW'}; frame loops: "
          f"{statistics.median(loop['threads']) / dloop:.2f} x")
    print(f"default vs lzf (previous default): {best / statistics.median(e2e['lzf']):.2f}x end to end, CPU "
          f"{statistics.median(cpu['threads']):.2f} vs {statistics.median(cpu['lzf']):.2f} ms/frame; "
          f"threads vs serial {best / statistics.median(e2e['serial']):.2f}x"
          + (f"; threads vs process pool {best / proc:.2f}x" if proc else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="300,1800",
                    help="recording lengths to measure, comma-separated (10 s and 60 s at 30 fps)")
    ap.add_argument("--base", type=int, default=12, help="rendered frames the recording cycles through")
    ap.add_argument("--format", default="mov", choices=("mov", "r3d", "folder"),
                    help="mov: the project's container (H.264 colour, PNG depth); r3d: the same frames as a "
                         "Record3D file (JPEG colour, LZFSE float depth), like an iPhone TrueDepth recording; "
                         "folder: PNG colour + 16-bit PNG depth files")
    ap.add_argument("--scene", default="easy", choices=("easy", "hard"),
                    help="synthetic scene preset (hard: clutter in the glove colours, more to label)")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved rounds of the decode/ingest rows")
    ap.add_argument("--workdir", type=Path, default=None, help="keep the recordings here (reused if present)")
    args = ap.parse_args()
    lengths = [int(x) for x in str(args.frames).split(",") if x.strip()]
    tmp = Path(tempfile.mkdtemp(prefix="bench_ingest_speed_"))
    workdir = args.workdir or tmp
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        paths = [make_recording(workdir, n, args.base, args.scene) for n in lengths]
        if args.format == "r3d":
            paths = [make_r3d(p) for p in paths]
        elif args.format == "folder":
            paths = [make_folder(p) for p in paths]
        from glovelabel.label import Labeller
        from glovelabel.shards import ShardMeta, ShardWriter

        with open_recording(paths[0]) as rec:
            frames = list(rec.frames(end=60))
            intr = rec.intrinsics
        res = ingest(paths[0], IngestOptions(out_dir=str(tmp / "warm"), end=30), progress=False)  # warm caches
        model = res.model
        lab = Labeller(model)
        t0, c0 = time.perf_counter(), time.process_time()
        labels = [lab.label(f.color, f.depth) for f in frames]
        label_ms = (time.perf_counter() - t0) / len(frames) * 1e3, (time.process_time() - c0) / len(frames) * 1e3
        i420 = [f.color_i420 for f in frames]
        if all(x is not None for x in i420):
            t0 = time.perf_counter()
            lab.chroma_gate()
            gate_ms = (time.perf_counter() - t0) * 1e3
            t0, c0 = time.perf_counter(), time.process_time()
            gated = [lab.label(f.color, f.depth, i420=x) for f, x in zip(frames, i420, strict=True)]
            gated_ms = (time.perf_counter() - t0) / len(frames) * 1e3, (time.process_time() - c0) / len(frames) * 1e3
            same = all((a == b).all() for a, b in zip(labels, gated, strict=True))
        t0, c0 = time.perf_counter(), time.process_time()
        with ShardWriter(tmp / "w.h5", ShardMeta("b", "s", "f", "-", intr), overwrite=True) as w:
            for f, lb in zip(frames, labels, strict=True):
                w.append(f.depth, lb, f.color, f.index, f.timestamp)
        write_ms = (time.perf_counter() - t0) / len(frames) * 1e3, (time.process_time() - c0) / len(frames) * 1e3
        print(f"label alone   {label_ms[0]:6.2f} ms/frame wall, {label_ms[1]:.2f} ms CPU (one thread)")
        if all(x is not None for x in i420):
            print(f"label gated   {gated_ms[0]:6.2f} ms/frame wall, {gated_ms[1]:.2f} ms CPU (chroma gate from the "
                  f"I420 planes, built once in {gate_ms:.0f} ms; labels {'identical' if same else 'DIFFER'})")
        print(f"write alone   {write_ms[0]:6.2f} ms/frame wall, {write_ms[1]:.2f} ms CPU (ShardWriter.append)")
        for i, (n, path) in enumerate(zip(lengths, paths, strict=True)):
            bench_length(path, n, args.repeat, tmp, model, with_process=i == 0)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
