"""Reading RealSense bags against the container reader, on the same 640x480 frames, same run.

Writes (in a temp dir) the frames of tools/bench/bench_decode.py (textured wall, moving box,
noise; 300 at 30 fps) four ways, then times one decode_only() pass of glovelabel.readers over
each (the fastest of --repeat passes):
  container       H.264 yuv420p colour + FFV1 depth .mkv (bench_decode's file): the baseline
  librealsense    RealSense Viewer layout, ROS 1 .bag: rgb8 colour, mono16 depth in 0.1 mm, depth
                  registered into the colour camera (depth -> colour rotation + 15 mm baseline)
  ros2-aligned    realsense-ros ROS 2 sqlite3: rgb8 + aligned_depth_to_color 16UC1 (no registration)
  ros2-mcap       the same layout in mcap
and prints frames/s and each bag's ratio to the container. The bags are written with the
tests' rosbags writer (tests/glovelabel/readers/conftest.py, loaded by path). Passes run one
after another on a shared machine: compare ratios from one run, and repeat on an idle one.

    .venv/bin/python tools/bench/bench_realsense.py [--frames 300] [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from glovelabel.camera import Intrinsics  # noqa: E402
from glovelabel.readers import decode_only, open_recording  # noqa: E402
from glovelabel.synth.formats import write_rgbd_container  # noqa: E402

W, H = 640, 480
K = (525.0, 525.0, 319.5, 239.5)
ANGLE = np.deg2rad(1.0)
R = np.array([[np.cos(ANGLE), 0, np.sin(ANGLE)], [0, 1, 0], [-np.sin(ANGLE), 0, np.cos(ANGLE)]])
T = np.array([-0.015, 0.0, 0.0])


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def write_bags(tmp: Path, frames: list, conf) -> dict[str, Path]:
    """The three bags of the module docstring from ``frames`` = [(RGB, depth mm)]."""
    out = {"librealsense": tmp / "rs.bag", "ros2-aligned": tmp / "ros2", "ros2-mcap": tmp / "ros2mcap"}
    with conf.BagWriter(out["librealsense"]) as b:
        b.write("/device_0/sensor_0/option/Depth Units/value", b.T["std_msgs/msg/Float32"](data=0.0001), 0)
        for prefix, rt, model in (("/device_0/sensor_0/Depth_0", (np.eye(3), np.zeros(3)), "Brown Conrady"),
                                  ("/device_0/sensor_1/Color_0", (R, T), "Inverse Brown Conrady")):
            b.write(prefix + "/info", b.T["realsense_msgs/msg/StreamInfo"](fps=30, encoding="x", is_recommended=1), 0)
            b.write(prefix + "/info/camera_info", b.camera_info(K, (W, H), model), 0)
            b.write(prefix + "/tf/0", b.transform(*rt), 0)
        for k, (rgb, mm) in enumerate(frames):
            t = 1000.0 + k / 30
            b.write("/device_0/sensor_1/Color_0/image/data", b.image(t, rgb, "rgb8"), int(k / 30 * 1e9) + 1)
            b.write("/device_0/sensor_0/Depth_0/image/data", b.image(t + 0.001, mm * np.uint16(10), "mono16"),
                    int(k / 30 * 1e9) + 2)
    for key, storage in (("ros2-aligned", "sqlite3"), ("ros2-mcap", "mcap")):
        with conf.BagWriter(out[key], ros2=True, storage=storage) as b:
            ns, cf = "/camera/camera", "camera_color_optical_frame"
            b.write(f"{ns}/color/camera_info", b.camera_info(K, (W, H), "plumb_bob", frame=cf), 1)
            b.write(f"{ns}/aligned_depth_to_color/camera_info", b.camera_info(K, (W, H), "plumb_bob", frame=cf), 1)
            for k, (rgb, mm) in enumerate(frames):
                t = 1000.0 + k / 30
                b.write(f"{ns}/color/image_raw", b.image(t, rgb, "rgb8", cf), int(t * 1e9) + 1)
                b.write(f"{ns}/aligned_depth_to_color/image_raw", b.image(t + 0.001, mm, "16UC1", cf), int(t * 1e9) + 2)
    return out


def timed(path: Path, repeat: int) -> tuple[float, int, str]:
    """(best frames/s of decode_only, frames, the registration it did) over ``repeat`` passes."""
    rec = open_recording(path)
    best, n = float("inf"), 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = decode_only(rec).n_frames
        best = min(best, time.perf_counter() - t0)
    return n / best, n, str(rec.source_info.get("registration", "none (aligned container)"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3, help="passes per measurement; the fastest counts")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    decode = _load("bench_decode", ROOT / "tools" / "bench" / "bench_decode.py")
    conf = _load("realsense_conf", ROOT / "tests" / "glovelabel" / "readers" / "conftest.py")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        frames = list(decode.make_frames(args.frames))
        paths = {"container": write_rgbd_container(tmp / "bench.mkv", [c for c, _ in frames], [d for _, d in frames],
                                                   fps=30, intrinsics=Intrinsics(*K, W, H), depth_unit_m=0.001)}
        paths.update(write_bags(tmp, frames, conf))
        res = {}
        for name, p in paths.items():
            size = sum(f.stat().st_size for f in (p.rglob("*") if p.is_dir() else [p]) if f.is_file())
            fps, n, reg = timed(p, args.repeat)
            res[name] = {"fps": fps, "frames": n, "MB": size / 1e6, "registration": reg}
    for r in res.values():
        r["over_container"] = r["fps"] / res["container"]["fps"]
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"{W}x{H}, {args.frames} frames, decode_only (RGB + metres), best of {args.repeat}")
    for name, r in res.items():
        print(f"{name:13s} {r['fps']:7.1f} frames/s  {r['over_container']:5.2f}x container  {r['MB']:7.1f} MB  "
              f"{r['registration']}")


if __name__ == "__main__":
    main()
