"""Benchmark the reviewer (glovelabel review) on 640x480 shards, headless (App.run_test).

Frames: the five real Redwood RGB-D frames cycled, with blob labels (tools/bench/bench_shards.py's
frames; smooth synthetic ones without that folder). Measures, against the issue's targets:

1. next frame fully drawn after the key, at 200x60 cells: ``n`` sent the way the terminal driver
   sends a key (Pilot's own idle waits are not in it), until Textual has painted the screen
   update rendered to escape codes: the key handled, the frame's drawing (made ahead while the reviewer looked at the previous one, or
   composed and turned into half-block cells now), then the screen composited and rendered
   to the terminal's escape sequences (what a real terminal would be sent; also timed for the
   bound action called directly with the whole screen rendered); p50 / p95 / max over
   ``--draws`` keys (target: p95 <= 50 ms); and the same for a held key, where every frame is
   composed after its key;
2. a stroke persisted after mouse-up: ``end_stroke`` (label map compressed, journal write,
   fsync) after a 20-point stroke; p95 (target <= 20 ms);
3. mouse-move handling: one ``extend_stroke`` (the work a move event does; the redraw is
   coalesced after the queued events) at radius 6 and 20 px; p95 (target <= 2 ms);
4. a scripted accept-only session over ``--frames`` frames (``a`` pressed that many times,
   each verdict fsync'd) and the merge at the end: frames/min the tool sustains.

    .venv/bin/python tools/bench/bench_review.py [--frames 1000] [--draws 100]

Timings are wall-clock on whatever machine runs it; on a shared machine they move with its load.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
# the escape codes are made for a truecolor terminal (tmux with Tc, kitty, ...), as in real use;
# Textual reads this when it is imported
os.environ.setdefault("TEXTUAL_COLOR_SYSTEM", "truecolor")

from bench_shards import load_frames  # noqa: E402

from glovelabel.camera import Intrinsics  # noqa: E402
from glovelabel.review.app import make_app  # noqa: E402
from glovelabel.review.session import ReviewSession  # noqa: E402
from glovelabel.review.widgets.frame_view import FrameView  # noqa: E402
from glovelabel.shards import ShardMeta, ShardWriter  # noqa: E402

H, W = 480, 640


def write_shard(path: Path, n: int) -> str:
    depths, labels, colors, source = load_frames()
    meta = ShardMeta(recording_id="bench", subject_id="s1", source_file="bench", source_sha256="0" * 64,
                     intrinsics=Intrinsics(525.0, 525.0, 319.5, 239.5, W, H))
    with ShardWriter(path, meta) as w:
        for k in range(n):
            j = k % len(depths)
            w.append(depths[j], labels[j], colors[j], source_index=k, timestamp=k / 30)
    return source


def fresh(path: Path, name: str) -> Path:
    """A copy of the benchmark shard for one part (no journal, no verdicts of another part)."""
    import shutil

    out = path.with_name(f"{name}-00000.h5")
    shutil.copyfile(path, out)
    return out


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a) * 1000, q))


def hook_paint(app, session) -> list[tuple[float, int]]:
    """Make the headless app render every screen update to escape codes, as it does for a real
    terminal (headless Textual skips that step), and note (time, session position) of each."""
    from textual._compositor import CompositorUpdate

    painted: list[tuple[float, int]] = []
    display = app._display

    def _display(screen, renderable) -> None:
        display(screen, renderable)
        if isinstance(renderable, CompositorUpdate):
            renderable.render_segments(app.console)
            painted.append((time.perf_counter(), session.position))

    app._display = _display
    return painted


async def key_to_paint(app, session, painted, key: str = "n") -> float:
    """Seconds from a key sent the way the terminal driver sends it to the first screen update
    painted after the cursor moved."""
    from textual import events

    pos, n = session.position, len(painted)
    t0 = time.perf_counter()
    ev = events.Key(key, key)
    ev.set_sender(app)
    app._driver.send_message(ev)
    while time.perf_counter() - t0 < 10:
        await asyncio.sleep(0)
        done = [t for t, p in painted[n:] if p != pos]
        if done:
            return done[0] - t0
    raise RuntimeError(f"key {key!r}: no screen update with the cursor moved within 10 s")


async def bench_draw(path: Path, draws: int) -> dict:
    s = ReviewSession([path])
    app = make_app(s)
    times, direct, held, compose = [], [], [], []
    async with app.run_test(size=(200, 60)) as pilot:
        fv = app.main.query_one(FrameView)
        painted = hook_paint(app, s)
        await pilot.pause()
        for k in range(draws):
            # a reviewer looks at a frame before the next key: the next frame is drawn ahead
            # meanwhile (a thread started 60 ms after the last key, ~30 ms), so the key finds
            # its drawing ready; 0.15 s is a quick look (a held key is timed below)
            await asyncio.sleep(0.15)
            await app.workers.wait_for_complete()
            await pilot.pause()
            if k % 2 == 0:  # the key as a terminal sends it, until the screen update is painted
                times.append(await key_to_paint(app, s, painted))
            else:  # the bound action called directly, then the whole screen to escape codes
                t0 = time.perf_counter()
                app.main.action_next()
                app.screen._compositor.render_full_update().render_segments(app.console)
                direct.append(time.perf_counter() - t0)
            compose.append(fv.last_draw_s)
        for _ in range(draws):  # a held key: each key comes before anything is drawn ahead
            held.append(await key_to_paint(app, s, painted))
        cells = (fv.size.width, fv.size.height)
        await pilot.press("q")
    s.close(merge=False)
    return {"draw": times, "direct": direct, "held": held, "compose": compose, "cells": cells}


def bench_strokes(path: Path, n: int = 50, fsync: bool = True) -> dict:
    s = ReviewSession([path], fsync=fsync)
    persist, moves = [], {6: [], 20: []}
    rng = np.random.default_rng(0)
    for k in range(n):
        radius = 6 if k % 2 == 0 else 20
        s.tool.radius, s.tool.cls = radius, 1 + k % 2
        x, y = (int(v) for v in rng.integers(100, 400, 2))
        s.begin_stroke(x, y)
        for _ in range(20):
            x, y = x + int(rng.integers(-15, 16)), y + int(rng.integers(-15, 16))
            t0 = time.perf_counter()
            s.extend_stroke(x, y)
            moves[radius].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        s.end_stroke()
        persist.append(time.perf_counter() - t0)
    s.close(merge=False)
    return {"persist": persist, "moves": moves}


async def bench_session(path: Path, n: int) -> dict:
    s = ReviewSession([path])
    app = make_app(s)
    async with app.run_test(size=(200, 60)) as pilot:
        await pilot.pause()
        t0 = time.perf_counter()
        for _ in range(n):
            await pilot.press("a")
        wall = time.perf_counter() - t0
        await pilot.press("q")
    accepted = s.counts()["accepted"]
    t1 = time.perf_counter()
    s.close(merge=True)
    return {"wall": wall, "accepted": accepted, "merge": time.perf_counter() - t1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000, help="frames of the accept-only session")
    ap.add_argument("--draws", type=int, default=100, help="next-frame keys timed")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench-00000.h5"
        t0 = time.perf_counter()
        source = write_shard(path, max(args.frames, 2 * args.draws + 2))
        print(f"shard: {max(args.frames, 2 * args.draws + 2)} frames 640x480 ({source}), written in "
              f"{time.perf_counter() - t0:.1f} s")
        r = asyncio.run(bench_draw(fresh(path, "draw"), args.draws))
        print(f"1. next frame drawn, frame view {r['cells'][0]}x{r['cells'][1]} cells in a 200x60 terminal, whole "
              f"screen composited to escape codes; target p95 <= 50 ms:")
        for name, key in (("key sent as the terminal sends it, until painted", "draw"), ("bound action called directly + whole screen", "direct"),
                          ("of which frame compose + cells", "compose"),
                          ("a held key (nothing drawn ahead; not the target's case)", "held")):
            v = r[key]
            print(f"   {name}: p50 {pct(v, 50):.1f} ms, p95 {pct(v, 95):.1f} ms, max {pct(v, 100):.1f} ms")
        r = bench_strokes(fresh(path, "strokes"))
        print(f"2. stroke persisted after mouse-up (compress + journal write + fsync): p50 {pct(r['persist'], 50):.2f} ms, "
              f"p95 {pct(r['persist'], 95):.2f} ms, max {pct(r['persist'], 100):.2f} ms; target p95 <= 20 ms")
        nf = bench_strokes(fresh(path, "strokes-nofsync"), fsync=False)["persist"]
        print(f"   the same without the fsync (what is not the disk's): p50 {pct(nf, 50):.2f} ms, p95 {pct(nf, 95):.2f} ms")
        for radius, m in r["moves"].items():
            print(f"3. mouse-move handling (extend_stroke, radius {radius} px): p50 {pct(m, 50):.3f} ms, "
                  f"p95 {pct(m, 95):.3f} ms, max {pct(m, 100):.3f} ms; target p95 <= 2 ms")
        r = asyncio.run(bench_session(fresh(path, "session"), args.frames))
        print(f"4. accept-only session: {r['accepted']} frames accepted in {r['wall']:.1f} s = "
              f"{60 * r['accepted'] / r['wall']:.0f} frames/min the tool sustains "
              f"(each verdict fsync'd, each next frame drawn at 200x60); merge into the shard {r['merge']:.1f} s")


if __name__ == "__main__":
    main()
