"""Parameter counts, mult-adds and CPU latency of a model.

Mult-adds follow DESIGN §6: a convolution costs output elements x k_h x k_w x in/groups, a
transposed convolution input elements x k_h x k_w x out/groups, a linear layer in x out per
sample. Normalisation, activations, pooling and additions are not counted (the thesis and
the usual profilers leave them out too).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class Profile:
    model: str
    params: int
    mult_adds: int
    input_shape: tuple[int, int, int]
    ms_per_sample: float
    batch: int
    threads: int

    def to_dict(self) -> dict:
        d = asdict(self)
        d["input_shape"] = list(self.input_shape)
        return d


def count_params(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters (BatchNorm running statistics are buffers and not counted)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def count_mult_adds(model: nn.Module, input_shape: tuple[int, ...]) -> int:
    """Mult-adds of one forward pass on a single sample of shape ``input_shape`` (C, H, W)."""
    total = 0

    def conv_hook(m: nn.Conv2d, inp, out):
        nonlocal total
        kh, kw = m.kernel_size
        total += out.numel() // out.shape[0] * kh * kw * (m.in_channels // m.groups)

    def deconv_hook(m: nn.ConvTranspose2d, inp, out):
        nonlocal total
        kh, kw = m.kernel_size
        x = inp[0]
        total += x.numel() // x.shape[0] * kh * kw * (m.out_channels // m.groups)

    def linear_hook(m: nn.Linear, inp, out):
        nonlocal total
        total += out.numel() // out.shape[0] * m.in_features

    handles = []
    for mod in model.modules():
        if isinstance(mod, nn.ConvTranspose2d):
            handles.append(mod.register_forward_hook(deconv_hook))
        elif isinstance(mod, nn.Conv2d):
            handles.append(mod.register_forward_hook(conv_hook))
        elif isinstance(mod, nn.Linear):
            handles.append(mod.register_forward_hook(linear_hook))
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            model(torch.zeros((1, *input_shape)))
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
    return int(total)


def measure_latency(model: nn.Module, input_shape: tuple[int, ...], batch: int = 1, warmup: int = 3,
                    iters: int = 20, threads: int | None = 1) -> float:
    """Median CPU milliseconds per *sample* of eval-mode inference at ``batch``."""
    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    model.eval()
    x = torch.randn((batch, *input_shape))
    times = []
    try:
        with torch.inference_mode():
            for _ in range(warmup):
                model(x)
            for _ in range(iters):
                t0 = time.perf_counter()
                model(x)
                times.append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(old_threads)
    times.sort()
    return 1000.0 * times[len(times) // 2] / batch


def profile_model(name: str, batch: int = 1, iters: int = 20, threads: int | None = 1,
                  input_shape: tuple[int, int, int] | None = None) -> Profile:
    """Profile the registered model ``name`` at its default input shape (or ``input_shape``)."""
    from hpe_train.models.registry import create_model, get_entry

    entry = get_entry(name)
    shape = tuple(input_shape or entry.input_shape)
    model = create_model(name)
    params = count_params(model)
    macs = count_mult_adds(model, shape)
    ms = measure_latency(model, shape, batch=batch, iters=iters, threads=threads) if iters > 0 else float("nan")
    return Profile(name, params, macs, shape, ms, batch, threads or torch.get_num_threads())
