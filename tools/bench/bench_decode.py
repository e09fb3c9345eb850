"""Decode-only throughput of the RGBD readers on a generated 640x480 recording.

Writes (in a temp dir) a container like `glovelabel synth`'s: H.264 yuv420p colour titled
COLOR + FFV1 gray16le depth (mm) titled DEPTH, 300 frames at 30 fps, of a moving textured
scene. Then, in the same run:
  baseline  PyAV alone: demux + decode both streams + to_ndarray (rgb24 / uint16)
  reader    glovelabel.readers decode_only(): the same plus pts pairing, depth -> float32
            metres with NaN, the all-invalid-depth check (what ingest pays before labelling),
            with the default background decode thread and with it off (prefetch=0)
  + label   the reader feeding a stand-in for ingest's per-frame labelling (HSV, two
            thresholds, median blur, connected components), prefetch on and off
and prints frames/s for each and the ratios. Passes run one after another, so on a shared,
loaded machine the ratios are noise: compare them on an otherwise idle machine. If the real Azure Kinect sample is present
it also times the Kinect registration step (depth 640x576 -> colour 1280x720 and 640x360). Ingest's target is >= 150 frames/s
end-to-end at 640x480 on the 2-core dev machine, so the reader must stay well above it.

    .venv/bin/python tools/bench/bench_decode.py [--frames 300] [--repeat 3] [--depth-codec ffv1|png] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from glovelabel.camera import Intrinsics  # noqa: E402
from glovelabel.readers import ReadOptions, decode_only, open_recording  # noqa: E402
from glovelabel.synth.formats import write_rgbd_container  # noqa: E402

W, H = 640, 480


def make_frames(n: int, seed: int = 0):
    """Yield (RGB uint8, depth uint16 mm): a textured wall, a moving box, sensor-like noise."""
    rng = np.random.default_rng(seed)
    jj, ii = np.meshgrid(np.arange(W), np.arange(H))
    texture = (rng.random((H // 8, W // 8)) * 80).astype(np.uint8).repeat(8, 0).repeat(8, 1)
    for i in range(n):
        color = np.empty((H, W, 3), np.uint8)
        color[..., 0] = texture + (jj // 4 + i) % 64
        color[..., 1] = texture // 2 + 60
        color[..., 2] = 200 - texture
        depth = (1200 + ii // 2).astype(np.uint16)
        x0, y0 = 100 + (3 * i) % 400, 120 + (2 * i) % 200
        color[y0:y0 + 120, x0:x0 + 100] = (40, 220, 60)
        depth[y0:y0 + 120, x0:x0 + 100] = 600 + (i % 50)
        depth += rng.integers(0, 4, (H, W), dtype=np.uint16)  # noise keeps FFV1 honest
        depth[rng.random((H, W)) < 0.02] = 0
        yield color, depth


def baseline(path: Path) -> int:
    """Decode both streams with PyAV alone (threaded), converting to ndarrays; no pairing."""
    import av

    n = 0
    with av.open(str(path)) as c:
        cs, ds = c.streams.video[0], c.streams.video[1]
        cs.thread_type = ds.thread_type = "AUTO"
        for packet in c.demux(cs, ds):
            for f in packet.decode():
                if packet.stream is cs:
                    f.to_ndarray(format="rgb24")
                    n += 1
                else:
                    f.to_ndarray()
    return n


def label_like(frame) -> None:
    """Roughly the per-frame OpenCV work of colour labelling (DESIGN §4)."""
    import cv2

    hsv = cv2.cvtColor(frame.color, cv2.COLOR_RGB2HSV)
    for lo, hi in (((50, 100, 50), (70, 255, 255)), ((140, 100, 50), (160, 255, 255))):
        cv2.connectedComponentsWithStats(cv2.medianBlur(cv2.inRange(hsv, lo, hi), 5))
    np.isfinite(frame.depth).sum()


def reader_pass(rec, prefetch: int, consume=None) -> int:
    options = ReadOptions(prefetch=prefetch)
    if consume is None:
        return decode_only(rec, options=options).n_frames
    n = 0
    for f in rec.frames(options=options):
        consume(f)
        n += 1
    return n


def best_of(fn, repeat: int) -> tuple[float, int]:
    best, n = float("inf"), 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = fn()
        best = min(best, time.perf_counter() - t0)
    return best, n


def kinect_register_ms(repeat: int = 10) -> dict[str, float] | None:
    """Median ms per frame of reprojecting the real Kinect depth (+ undistorting colour)."""
    import av

    path = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "azure-kinect-pyk4a" / "recording.mkv"
    if not path.is_file():
        return None
    with av.open(str(path)) as c:
        rgb = next(c.decode(video=0)).to_ndarray(format="rgb24")
    with av.open(str(path)) as c:
        raw = next(c.decode(video=1)).to_ndarray()
    out = {}
    for scale in (1.0, 0.5):
        reg = open_recording(path, scale=scale)._reg
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            reg.register(raw)
            reg.color(rgb)
            times.append(time.perf_counter() - t0)
        out[f"{reg.out_w}x{reg.out_h}"] = 1000 * float(np.median(times))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3, help="passes per measurement; the fastest counts")
    ap.add_argument("--depth-codec", choices=("ffv1", "png"), default="ffv1",
                    help="ffv1 -> .mkv (the Matroska layout), png -> .mov (the QuickTime layout)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("bench.mkv" if args.depth_codec == "ffv1" else "bench.mov")
        frames = list(make_frames(args.frames))
        t0 = time.perf_counter()
        write_rgbd_container(path, [c for c, _ in frames], [d for _, d in frames], fps=30,
                             intrinsics=Intrinsics(525.0, 525.0, 319.5, 239.5, W, H), depth_unit_m=0.001,
                             depth_codec=args.depth_codec)
        write_s = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        tb, nb = best_of(lambda: baseline(path), args.repeat)
        rec = open_recording(path)
        default_prefetch = rec.default_prefetch
        tr, nr = best_of(lambda: reader_pass(rec, default_prefetch), args.repeat)
        t0_, n0 = best_of(lambda: reader_pass(rec, 0), args.repeat)
        tl, nl = best_of(lambda: reader_pass(rec, default_prefetch, label_like), args.repeat)
        tl0, nl0 = best_of(lambda: reader_pass(rec, 0, label_like), args.repeat)
    res = {
        "file": f"{W}x{H} H.264 + {args.depth_codec.upper()} depth, {args.frames} frames, {size_mb:.1f} MB "
                f"(written in {write_s:.1f} s)",
        "baseline_fps": nb / tb, "reader_fps": nr / tr, "reader_no_prefetch_fps": n0 / t0_,
        "reader_over_baseline": (nr / tr) / (nb / tb),
        "label_fps": nl / tl, "label_no_prefetch_fps": nl0 / tl0, "frames": nr,
        "kinect_register_ms": kinect_register_ms(),
    }
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(res["file"])
    print(f"baseline (PyAV decode + to_ndarray):  {res['baseline_fps']:7.1f} frames/s")
    print(f"reader decode_only, prefetch on:      {res['reader_fps']:7.1f} frames/s "
          f"({res['reader_over_baseline']:.2f}x baseline)")
    print(f"reader decode_only, prefetch off:     {res['reader_no_prefetch_fps']:7.1f} frames/s")
    print(f"reader + label-like work, prefetch on:  {res['label_fps']:7.1f} frames/s "
          f"({res['label_fps'] / res['label_no_prefetch_fps']:.2f}x prefetch off: "
          f"{res['label_no_prefetch_fps']:.1f})")
    for grid, ms in (res["kinect_register_ms"] or {}).items():
        print(f"Azure Kinect registration to {grid}: {ms:6.1f} ms/frame")


if __name__ == "__main__":
    main()
