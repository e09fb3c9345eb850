"""Building blocks shared by the pose networks: MobileNetV3 inverted residuals with
Squeeze-and-Excitation and H-Swish (§6.1-6.2), and ResNet-v1 bottlenecks (CrossInfoNet, §5.3).

Every block takes ``act_layer`` and ``norm_layer`` (module classes). Optional parts (expansion,
SE, shortcut projection) are ``nn.Identity()`` when absent, so each ``forward`` is straight-line
code without data-dependent branches and traces/exports cleanly (torch.jit.trace, ONNX).

Networks are described as tables of :class:`BneckSpec` rows turned into modules by
:func:`build_bnecks`, in the style of the MobileNetV3 paper's Table 2.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import nn

from glovelabel.errors import ConfigError
from hpe_train.models.joints import FINGER_JOINTS, NUM_JOINTS, PALM_JOINTS

__all__ = [
    "ACTIVATIONS", "BneckSpec", "ConvNormAct", "FINGER_JOINTS", "HSwish", "InvertedResidual",
    "NUM_JOINTS", "PALM_JOINTS", "ResNetBottleneck", "SqueezeExcite", "build_bnecks", "make_divisible",
    "subnetwork_counts",
]

LayerFactory = Callable[..., nn.Module]

# H-Swish(x) = x * ReLU6(x + 3) / 6 (thesis eq. 9); torch's module exports to ONNX HardSwish.
HSwish = nn.Hardswish

ACTIVATIONS: dict[str, LayerFactory] = {"RE": nn.ReLU, "HS": nn.Hardswish}


def make_divisible(v: float, divisor: int = 8, min_value: int | None = None) -> int:
    """Round a channel count to the nearest multiple of ``divisor``, never more than 10 % down
    (the rule of the MobileNet reference code, so SE widths match published models)."""
    min_value = min_value or divisor
    new_v = max(min_value, int(v + divisor / 2) // divisor * divisor)
    if new_v < 0.9 * v:
        new_v += divisor
    return new_v


class ConvNormAct(nn.Sequential):
    """Conv2d ('same' padding for odd kernels) + norm + activation; the convolution has a bias
    only when there is no norm layer (a bias before BatchNorm is redundant)."""

    def __init__(self, in_chs: int, out_chs: int, kernel: int = 1, stride: int = 1, groups: int = 1,
                 norm_layer: LayerFactory | None = nn.BatchNorm2d, act_layer: LayerFactory | None = nn.ReLU):
        conv = nn.Conv2d(in_chs, out_chs, kernel, stride, (kernel - 1) // 2, groups=groups,
                         bias=norm_layer is None)
        super().__init__(conv, norm_layer(out_chs) if norm_layer else nn.Identity(),
                         act_layer() if act_layer else nn.Identity())
        self.in_chs, self.out_chs = in_chs, out_chs


class SqueezeExcite(nn.Module):
    """Channel attention (Hu et al. 2018): global average pool, 1x1 reduce + act, 1x1 expand,
    gate, multiply. MobileNetV3 uses ReLU inside and a hard-sigmoid gate."""

    def __init__(self, chs: int, rd_chs: int, act_layer: LayerFactory = nn.ReLU,
                 gate_layer: LayerFactory = nn.Hardsigmoid):
        super().__init__()
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.reduce = nn.Conv2d(chs, rd_chs, 1, bias=True)
        self.act = act_layer()
        self.expand = nn.Conv2d(rd_chs, chs, 1, bias=True)
        self.gate = gate_layer()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.gate(self.expand(self.act(self.reduce(self.pool(x)))))
        return x * s


class InvertedResidual(nn.Module):
    """MobileNetV3 bottleneck: 1x1 expand (skipped when ``mid_chs == in_chs``), k x k depth-wise
    conv with the stride, optional SE, linear 1x1 projection; identity residual when the shape
    is preserved."""

    def __init__(self, in_chs: int, mid_chs: int, out_chs: int, kernel: int = 3, stride: int = 1,
                 se: bool = False, act_layer: LayerFactory = nn.ReLU,
                 norm_layer: LayerFactory = nn.BatchNorm2d, se_divisor: int = 8):
        super().__init__()
        self.has_residual = stride == 1 and in_chs == out_chs
        self.expand = (ConvNormAct(in_chs, mid_chs, 1, norm_layer=norm_layer, act_layer=act_layer)
                       if mid_chs != in_chs else nn.Identity())
        self.dw = ConvNormAct(mid_chs, mid_chs, kernel, stride, groups=mid_chs, norm_layer=norm_layer,
                              act_layer=act_layer)
        self.se = SqueezeExcite(mid_chs, make_divisible(mid_chs / 4, se_divisor)) if se else nn.Identity()
        self.project = ConvNormAct(mid_chs, out_chs, 1, norm_layer=norm_layer, act_layer=None)
        self.in_chs, self.out_chs = in_chs, out_chs

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.project(self.se(self.dw(self.expand(x))))
        # `has_residual` is fixed at construction, so tracing sees one straight path.
        return x + y if self.has_residual else y


@dataclass(frozen=True)
class BneckSpec:
    """One row of a MobileNetV3-style table: depth-wise kernel (px), expanded width, output
    channels, SE on/off, activation ("RE" ReLU or "HS" H-Swish), stride."""

    kernel: int
    exp: int
    out: int
    se: bool
    act: str
    stride: int


def build_bnecks(in_chs: int, specs: Sequence[BneckSpec],
                 norm_layer: LayerFactory = nn.BatchNorm2d) -> list[InvertedResidual]:
    """Turn a table of :class:`BneckSpec` rows into chained :class:`InvertedResidual` blocks."""
    blocks = []
    for s in specs:
        if s.act not in ACTIVATIONS:
            raise ConfigError(f"unknown activation {s.act!r}; expected one of {sorted(ACTIVATIONS)}")
        blocks.append(InvertedResidual(in_chs, s.exp, s.out, s.kernel, s.stride, s.se,
                                       act_layer=ACTIVATIONS[s.act], norm_layer=norm_layer))
        in_chs = s.out
    return blocks


class ResNetBottleneck(nn.Module):
    """ResNet-v1 bottleneck as in TF-slim (CrossInfoNet's reference code): 1x1 to ``mid_chs``,
    3x3 with the stride, 1x1 to ``out_chs`` (no activation), added to the shortcut, then the
    activation. The shortcut is the identity, a 1x1/stride max-pool subsample when only the
    resolution changes, or a 1x1 projection conv + norm when the width changes."""

    def __init__(self, in_chs: int, mid_chs: int, out_chs: int, stride: int = 1,
                 act_layer: LayerFactory = nn.ReLU, norm_layer: LayerFactory = nn.BatchNorm2d):
        super().__init__()
        if in_chs != out_chs:
            self.shortcut: nn.Module = ConvNormAct(in_chs, out_chs, 1, stride, norm_layer=norm_layer,
                                                   act_layer=None)
        elif stride > 1:
            self.shortcut = nn.MaxPool2d(1, stride)
        else:
            self.shortcut = nn.Identity()
        self.conv1 = ConvNormAct(in_chs, mid_chs, 1, norm_layer=norm_layer, act_layer=act_layer)
        self.conv2 = ConvNormAct(mid_chs, mid_chs, 3, stride, norm_layer=norm_layer, act_layer=act_layer)
        self.conv3 = ConvNormAct(mid_chs, out_chs, 1, norm_layer=norm_layer, act_layer=None)
        self.act = act_layer()
        self.in_chs, self.out_chs = in_chs, out_chs

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.shortcut(x) + self.conv3(self.conv2(self.conv1(x))))


class _PartView(nn.Module):
    """Runs the whole network but exposes only ``parts`` as submodules, so the profiler's hooks
    and parameter walk see just that subnetwork."""

    def __init__(self, full: nn.Module, parts: Sequence[nn.Module]):
        super().__init__()
        self.parts = nn.ModuleList(parts)
        object.__setattr__(self, "full", full)  # not registered: its other modules stay unhooked

    def forward(self, x: torch.Tensor):
        return self.full(x)


def subnetwork_counts(model: nn.Module, input_shape: tuple[int, int, int] = (1, 96, 96)) -> dict[str, tuple[int, int]]:
    """(parameters, mult-adds per sample at ``input_shape``) of each subnetwork a pose model lists
    in ``model.subnetworks()`` (extractor / refiner / regressor), counted as
    :mod:`hpe_train.profiling` counts whole models."""
    from hpe_train.profiling import count_mult_adds, count_params

    return {name: (count_params(_PartView(model, mods)), count_mult_adds(_PartView(model, mods), input_shape))
            for name, mods in model.subnetworks().items()}
