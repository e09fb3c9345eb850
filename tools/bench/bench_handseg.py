"""Benchmark HandSeg: inference ms/frame at 320x240 (batch 1, one thread) and training samples/s.

Prints, for handseg-8 (and --variants): eval-mode forward latency (median of timed runs),
the ratio to the thesis's iPhone X (22-25 ms) and to the DESIGN anchor for Listing 1 in PyTorch
on one core (~9.5 ms), and training throughput (forward + cross-entropy + backward + Adam step,
batch 32, random inputs, so data loading is excluded), and the post-processing cost per 320x240
frame: the thesis's largest component per hand (baseline) against the component vote; with
--crop WxH also training throughput on WxH windows (`seg train --crop`), as a ratio to whole
320x240 frames measured in the same run. Usage:

    .venv/bin/python tools/bench/bench_handseg.py [--variants 8 16] [--threads 1] [--train-steps 5]
                                                  [--batch 32] [--crop 160x128]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch


def train_samples_per_s(model, batch: int, steps: int, h: int = 240, w: int = 320) -> float:
    opt = torch.optim.Adam(model.parameters(), lr=2e-4, betas=(0.5, 0.999))
    loss_fn = torch.nn.CrossEntropyLoss()
    x = torch.rand(batch, 1, h, w) * 2 - 1
    y = torch.randint(0, 3, (batch, h, w))
    model.train()
    times = []
    for i in range(steps + 1):
        t0 = time.perf_counter()
        opt.zero_grad()
        loss_fn(model(x), y).backward()
        opt.step()
        if i:  # the first step allocates buffers; not timed
            times.append(time.perf_counter() - t0)
    return batch / statistics.median(times)


def postprocess_ms(iters: int = 200) -> tuple[float, float]:
    """Median ms per 320x240 frame of keep_largest_components and component_vote on a frame with
    two hand blobs, a left/right mix inside one of them and stray blobs (what a weak net outputs)."""
    import numpy as np

    from hpe_train.seg.metrics import component_vote, keep_largest_components

    rng = np.random.default_rng(0)
    lab = np.zeros((240, 320), np.uint8)
    lab[60:140, 40:100] = 1
    lab[100:140, 80:100] = 2
    lab[70:160, 200:260] = 2
    lab[rng.random((240, 320)) < 0.002] = 1
    probs = np.full((3, 240, 320), 0.1, np.float32)
    for c in range(3):
        probs[c][lab == c] = 0.8
    out = []
    for fn, arg in ((keep_largest_components, lab), (component_vote, probs)):
        times = []
        for _ in range(iters):
            t0 = time.perf_counter()
            fn(arg)
            times.append(time.perf_counter() - t0)
        out.append(1000 * statistics.median(times))
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", type=int, nargs="+", default=[8])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--train-steps", type=int, default=5)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--crop", default=None, help="also time training on WxH windows, e.g. 160x128")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    from hpe_train.models.registry import create_model
    from hpe_train.profiling import count_mult_adds, count_params, measure_latency

    print(f"torch {torch.__version__}, {a.threads} thread(s), input 1x240x320")
    for c in a.variants:
        m = create_model(f"handseg-{c}")
        ms = measure_latency(m, (1, 240, 320), batch=1, warmup=5, iters=a.iters, threads=a.threads)
        sps = train_samples_per_s(m, a.batch, a.train_steps)
        print(f"handseg-{c}: params {count_params(m):,}  mult-adds {count_mult_adds(m, (1, 240, 320)) / 1e6:.2f} M")
        print(f"  inference batch 1: {ms:.2f} ms/frame (target <= 10 ms) | iPhone X 22-25 ms: {22 / ms:.1f}-"
              f"{25 / ms:.1f}x faster | DESIGN anchor 9.5 ms: {9.5 / ms:.2f}x faster")
        print(f"  training batch {a.batch}: {sps:.1f} samples/s ({1000 / sps:.1f} ms/sample)")
        if a.crop:
            cw, ch = (int(v) for v in a.crop.lower().split("x"))
            cps = train_samples_per_s(m, a.batch, a.train_steps, h=ch, w=cw)
            print(f"  training batch {a.batch} on {cw}x{ch} windows: {cps:.1f} samples/s "
                  f"({cps / sps:.2f}x whole frames)")
    lc, cv = postprocess_ms()
    print(f"post-processing 320x240: largest component {lc:.2f} ms/frame (baseline), component vote "
          f"{cv:.2f} ms/frame ({cv / lc:.2f}x the baseline)")


if __name__ == "__main__":
    main()
