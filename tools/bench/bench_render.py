"""Benchmark the synthetic renderer and the hand SDF on one core.

Prints, for each case, the best CPU time of N runs (ms, single thread) and the speed target:
  A  640x480, two hands + two forearms + wall + table + 4 clutter objects, colour   (target <= 300 ms)
  B  320x240, one hand, depth only                                                 (target <= 100 ms)
  C  hand_sdf on 1e6 points (ms, and million points / s)
and a baseline measured in the same run: case B rendered by plain sphere tracing of every
pixel in the hand's bounding box from its bounding-sphere entry (no proxies, no secant
steps), with the speed-up ratio of the real renderer over it.

Usage: .venv/bin/python tools/bench/bench_render.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from glovelabel.camera import Intrinsics  # noqa: E402
from glovelabel.synth import (  # noqa: E402
    Box,
    Capsule,
    Ellipsoid,
    HandInstance,
    HandShape,
    Plane,
    RoundedCone,
    Scene,
    Sphere,
    euler_rotation,
    hand_geometry,
    hand_sdf,
    hand_sdf_geometry,
    render,
    theta_from,
)

K640 = Intrinsics(475.0, 475.0, 319.5, 239.5, 640, 480)


def scene_a() -> Scene:
    left = HandInstance(theta_from((-0.10, 0.05, 0.55), (0, 20, 10)), side="left", glove_rgb=(30, 200, 60))
    right = HandInstance(theta_from((0.10, 0.05, 0.50), (10, -20, -10), [[40, 0, 60, 30]] * 4 + [[30, 0, 30, 30]]),
                         shape=HandShape.default().scaled(0.95), side="right", glove_rgb=(200, 40, 160))
    prims = (
        Plane((0, 0, 1.3), (0, 0, -1), (170, 160, 150)),
        Plane((0, 0.35, 0), (0, -1, 0), (120, 90, 60)),
        Capsule((-0.10, 0.06, 0.56), (-0.12, 0.30, 0.62), 0.028),
        RoundedCone((0.10, 0.06, 0.51), (0.14, 0.30, 0.60), 0.027, 0.035),
        Ellipsoid((0.0, -0.25, 1.0), (0.08, 0.11, 0.09)),
        Box((0.25, 0.15, 0.9), (0.05, 0.08, 0.05), euler_rotation(10, 30, 0), 0.01),
        Box((-0.3, 0.25, 0.85), (0.06, 0.04, 0.08), euler_rotation(0, 20, 0), 0.0),
        Sphere((-0.25, -0.1, 0.8), 0.06, (200, 50, 50)),
    )
    return Scene((left, right), prims)


def scene_b() -> Scene:
    th = theta_from((0.0, 0.05, 0.5), (15, -20, 5), [[20, 5, 30, 10], [30, 0, 40, 20], [45, 0, 60, 30],
                                                       [60, -5, 70, 40], [20, 10, 20, 20]])
    return Scene((HandInstance(th, side="left"),), ())


WALL: dict = {}


def best_ms(fn, repeat: int, name: str = "") -> float:
    """Best CPU time of this process per call, ms. CPU time rather than wall time because the
    machine may be shared: other processes inflate wall time but hardly our own CPU time. The
    best wall time is kept in ``WALL[name]`` for reference."""
    fn()  # warm-up
    cpu, wall = [], []
    for _ in range(repeat):
        t, w = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - t)
        wall.append(time.perf_counter() - w)
    WALL[name] = 1000.0 * min(wall)
    return 1000.0 * min(cpu)


def naive_hand_depth(scene: Scene, intr: Intrinsics) -> np.ndarray:
    """Baseline: sphere-trace every pixel of the hand's bounding box from its bounding sphere."""
    h = scene.hands[0]
    geom = hand_geometry(np.asarray(h.theta), h.shape, h.side)
    cen, rad = geom.bounding_spheres()
    c = cen.mean(axis=0)
    R = float(np.max(np.linalg.norm(cen - c, axis=1) + rad))
    uv = intr.project(np.array([c + s * R for s in np.vstack([np.eye(3), -np.eye(3)])]))
    j0, j1 = max(int(uv[:, 0].min() - 5), 0), min(int(uv[:, 0].max() + 5), intr.width)
    i0, i1 = max(int(uv[:, 1].min() - 5), 0), min(int(uv[:, 1].max() + 5), intr.height)
    jj, ii = np.meshgrid(np.arange(j0, j1, dtype=float), np.arange(i0, i1, dtype=float))
    d = np.stack([(jj.ravel() - intr.cx) / intr.fx, (ii.ravel() - intr.cy) / intr.fy, np.ones(jj.size)], 1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    b = d @ c
    disc = b * b - (c @ c - R * R)
    t = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t_far = np.where(disc > 0, b + np.sqrt(np.maximum(disc, 0)), 0)
    active = np.flatnonzero(np.isfinite(t))
    hit = np.zeros(len(t), bool)
    for _ in range(200):
        if not active.size:
            break
        s = hand_sdf_geometry(d[active] * t[active, None], geom)
        t[active] += s
        conv = s < 1e-6
        hit[active[conv]] = True
        active = active[~conv & (t[active] < t_far[active])]
    out = np.full((intr.height, intr.width), np.nan, np.float32)
    z = np.where(hit, t * d[:, 2], np.nan)
    out[i0:i1, j0:j1] = z.reshape(jj.shape)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed runs per case (best is reported)")
    args = ap.parse_args()
    a, b = scene_a(), scene_b()
    k320 = K640.scaled(0.5)
    ms_a = best_ms(lambda: render(a, K640, want_color=True), args.repeat, "A")
    ms_b = best_ms(lambda: render(b, k320, want_color=False), args.repeat, "B")
    ms_naive = best_ms(lambda: naive_hand_depth(b, k320), max(1, args.repeat // 2), "naive")
    th = np.asarray(b.hands[0].theta)
    pts = np.random.default_rng(0).uniform(-0.12, 0.12, (1_000_000, 3)) + [0.0, -0.05, 0.5]
    ms_c = best_ms(lambda: hand_sdf(pts, th), max(1, args.repeat // 2), "C")

    rb = render(b, k320, want_color=False)
    nb = naive_hand_depth(b, k320)
    both = np.isfinite(rb.depth) & np.isfinite(nb)
    diff = np.abs(rb.depth[both] - nb[both]) * 1000 if both.any() else np.array([np.nan])
    # On grazing silhouette rays a 1e-6 m SDF tolerance allows mm along the ray: report the p99 too.
    agree = f"p99 {np.percentile(diff, 99):.4f} mm, max {diff.max():.3f} mm"
    print("CPU ms per frame, single thread (best of runs; wall time in brackets)")
    print(f"A  640x480 two hands + scene + colour : {ms_a:7.1f} ms [{WALL['A']:.0f}]  (target <= 300 ms) "
          f"{'OK' if ms_a <= 300 else 'SLOW'}")
    print(f"B  320x240 one hand, depth only       : {ms_b:7.1f} ms [{WALL['B']:.0f}]  (target <= 100 ms) "
          f"{'OK' if ms_b <= 100 else 'SLOW'}")
    print(f"   baseline: plain sphere tracing of B: {ms_naive:7.1f} ms   -> renderer is {ms_naive / ms_b:.1f}x faster;"
          f" hand pixels {int((rb.labels > 0).sum())} vs {int(np.isfinite(nb).sum())},"
          f" depth difference {agree}")
    print(f"C  hand_sdf, 1e6 points               : {ms_c:7.1f} ms   ({1000.0 / ms_c:.2f} M points/s)")


if __name__ == "__main__":
    main()
