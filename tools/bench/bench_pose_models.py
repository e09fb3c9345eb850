"""Benchmark CrossInfoNet against CrossInfoMobileNet, and compare every pose model's size with the thesis.

Default: CPU inference ms/sample (eval mode, median over ``--iters`` batches of ``--batch``,
96x96 input) with one thread and with all threads, for ``crossinfonet`` and
``crossinfomobilenet-640``, and their ratio measured in the same run; plus the parameter and
mult-add ratios. Thesis (§6.8, GTX 1070, batch 128): 0.94 vs 0.60 ms/sample = 1.56x faster,
2.21x fewer parameters, 2.37x fewer mult-adds.

``--table`` prints (as Markdown, the tables of docs/models.md) params and mult-adds of every
registered pose model and of each subnetwork next to the thesis's Table 3 / §6.3 numbers.

    .venv/bin/python tools/bench/bench_pose_models.py [--batch 128] [--iters 3] [--json]
    .venv/bin/python tools/bench/bench_pose_models.py --table
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import torch  # noqa: E402

from hpe_train.models import create_model, list_models  # noqa: E402
from hpe_train.models.blocks import subnetwork_counts  # noqa: E402
from hpe_train.profiling import count_mult_adds, count_params, measure_latency  # noqa: E402

INPUT = (1, 96, 96)
from hpe_train.models.thesis import THESIS_MS_PER_SAMPLE as THESIS_MS  # noqa: E402
from hpe_train.models.thesis import THESIS_PARTS  # noqa: E402
from hpe_train.models.thesis import THESIS_SIZES as THESIS  # noqa: E402
PAIR = ("crossinfonet", "crossinfomobilenet-640")


def _pct(got: float, ref: float) -> str:
    return f"{100 * (got / ref - 1):+.2f} %"


def size_table() -> str:
    """Markdown tables: whole models, then subnetworks, ours vs the thesis."""
    lines = ["| model | params | thesis | diff | mult-adds (M) | thesis (M) | diff |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for name in list_models(task="pose"):
        m = create_model(name)
        p, macs = count_params(m), count_mult_adds(m, INPUT)
        tp, tm = THESIS[name]
        lines.append(f"| {name} | {p:,} | {tp:,} | {_pct(p, tp)} | {macs / 1e6:.3f} | {tm / 1e6:.3f} "
                     f"| {_pct(macs, tm)} |")
    lines += ["", "| model | subnetwork | params (M) | thesis (M) | diff | mult-adds (M) | thesis (M) | diff |",
              "|---|---|---:|---:|---:|---:|---:|---:|"]
    for name, parts in THESIS_PARTS.items():
        counts = subnetwork_counts(create_model(name), INPUT)
        for part, (tp, tm) in parts.items():
            p, macs = counts[part]
            lines.append(f"| {name} | {part} | {p / 1e6:.3f} | {tp / 1e6:g} | {_pct(p, tp)} "
                         f"| {macs / 1e6:.3f} | {tm / 1e6:.6g} | {_pct(macs, tm)} |")
    return "\n".join(lines)


def bench(batch: int, iters: int, warmup: int) -> dict:
    """Latency (ms/sample) of the two models at 1 and all threads, sizes, and the ratios."""
    from rich.progress import Progress

    all_threads = torch.get_num_threads()
    models = {n: create_model(n).eval() for n in PAIR}
    res: dict = {"batch": batch, "iters": iters, "threads_all": all_threads, "models": {}}
    for n, m in models.items():
        res["models"][n] = {"params": count_params(m), "mult_adds": count_mult_adds(m, INPUT)}
    thread_settings = [1] if all_threads == 1 else [1, all_threads]
    with Progress(transient=True) as progress:
        task = progress.add_task("timing", total=len(thread_settings) * len(models))
        for t in thread_settings:
            for n, m in models.items():
                progress.update(task, description=f"{n} x{t} thread(s)")
                res["models"][n][f"ms_per_sample_{t}t"] = measure_latency(m, INPUT, batch=batch, warmup=warmup,
                                                                          iters=iters, threads=t)
                progress.advance(task)
    ref, new = (res["models"][n] for n in PAIR)
    res["ratios"] = {"params": ref["params"] / new["params"], "mult_adds": ref["mult_adds"] / new["mult_adds"]}
    for t in thread_settings:
        res["ratios"][f"speed_{t}t"] = ref[f"ms_per_sample_{t}t"] / new[f"ms_per_sample_{t}t"]
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=128, help="samples per timed forward pass")
    ap.add_argument("--iters", type=int, default=3, help="timed batches per setting (median reported)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed batches before timing")
    ap.add_argument("--table", action="store_true", help="print the size tables of docs/models.md and exit")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    a = ap.parse_args()
    if a.table:
        print(size_table())
        return
    res = bench(a.batch, a.iters, a.warmup)
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print(f"CPU inference, batch {a.batch}, 96x96 input, median of {a.iters} batches "
          f"(torch {torch.__version__}, {res['threads_all']} threads available)")
    cols = [k for k in res["models"][PAIR[0]] if k.startswith("ms_per_sample")]
    print(f"{'model':26s} {'params':>12s} {'mult-adds':>12s} " + " ".join(f"{c[14:] + ' ms/smp':>11s}" for c in cols)
          + f" {'thesis GPU ms':>13s}")
    for n in PAIR:
        r = res["models"][n]
        print(f"{n:26s} {r['params']:12,d} {r['mult_adds'] / 1e6:11.2f}M "
              + " ".join(f"{r[c]:11.3f}" for c in cols) + f" {THESIS_MS[n]:13.2f}")
    rt = res["ratios"]
    print(f"ratio crossinfonet / crossinfomobilenet-640: params {rt['params']:.2f}x (thesis 2.21x), "
          f"mult-adds {rt['mult_adds']:.2f}x (thesis 2.37x), "
          + ", ".join(f"speed {k[6:]} {v:.2f}x" for k, v in rt.items() if k.startswith("speed"))
          + " (thesis 1.56x on a GTX 1070)")


if __name__ == "__main__":
    main()
