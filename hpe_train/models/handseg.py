"""HandSeg: the U-Net-like depth segmenter of the thesis (§3.3, Listing 1).

The architecture is data: :data:`HANDSEG_BLOCKS` lists every block (channel widths as
multiples of the first-block width ``c``) and :class:`HandSeg` builds modules from it with one
loop. With ``c`` in {8, 16, 32, 64} the parameter counts are exactly those of Listing 1
(78,795 / 312,467 / 1,244,451 / 4,966,979).

Input: (N, 1, H, W) depth normalised by eq. (1) (see :func:`hpe_train.seg.dataset.normalize_depth`),
H and W multiples of 16 (320x240 in the thesis). Output: (N, 3, H, W) logits for background,
left hand, right hand; the label is the argmax over channels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

from hpe_train.models.registry import register_model

IN = -1  # marker: the network's input channels (1 depth channel)
OUT = -2  # marker: the number of classes (3)


@dataclass(frozen=True)
class BlockSpec:
    """One block of HandSeg; channel counts are multiples of ``c`` (or IN / OUT)."""

    kind: str  # "down": 3x3/2 conv; "up": 4x4/2 transposed conv then concat a skip; "head": 4x4/2 transposed conv
    in_mult: int
    out_mult: int
    norm: bool
    act: str | None  # "leaky_relu" | "relu" | None
    save: bool = False  # keep this block's output as a skip for the decoder
    skip: int | None = None  # index among the saved outputs concatenated *before* this block's output


# Listing 1, row by row. Resolutions are (H x W) for the thesis's 240x320 input.
HANDSEG_BLOCKS: tuple[BlockSpec, ...] = (
    BlockSpec("down", IN, 1, False, "leaky_relu", save=True),  # encoder 1 (conv_1, no BN): c @ 120x160
    BlockSpec("down", 1, 2, True, "leaky_relu", save=True),  # encoder 2 (conv_2, bn_2): 2c @ 60x80
    BlockSpec("down", 2, 4, True, "leaky_relu", save=True),  # encoder 3 (conv_3, bn_3): 4c @ 30x40
    BlockSpec("down", 4, 8, True, "relu"),  # encoder 4 (conv_4, bn_4, plain ReLU): 8c @ 15x20
    BlockSpec("up", 8, 4, True, "relu", skip=2),  # decoder 1 (up_1) + encoder 3: 4c+4c @ 30x40
    BlockSpec("up", 8, 2, True, "relu", skip=1),  # decoder 2 (up_2) + encoder 2: 2c+2c @ 60x80
    BlockSpec("up", 4, 1, True, "relu", skip=0),  # decoder 3 (up_3) + encoder 1: c+c @ 120x160
    BlockSpec("head", 2, OUT, False, None),  # out: transposed conv to 3 logits @ 240x320
)


class DownBlock(nn.Module):
    """3x3 stride-2 convolution, optional normalisation, activation (halves H and W)."""

    def __init__(self, cin: int, cout: int, norm_layer: Callable[[int], nn.Module] | None,
                 act_layer: Callable[[], nn.Module]):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel_size=3, stride=2, padding=1)
        self.norm = norm_layer(cout) if norm_layer else nn.Identity()
        self.act = act_layer()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.conv(x)))


class UpBlock(nn.Module):
    """4x4 stride-2 transposed convolution, normalisation, activation (doubles H and W), then
    the saved encoder activation is concatenated in front, as Listing 1's ``UpConvolution``."""

    def __init__(self, cin: int, cout: int, norm_layer: Callable[[int], nn.Module] | None,
                 act_layer: Callable[[], nn.Module]):
        super().__init__()
        self.deconv = nn.ConvTranspose2d(cin, cout, kernel_size=4, stride=2, padding=1)
        self.norm = norm_layer(cout) if norm_layer else nn.Identity()
        self.act = act_layer()

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return torch.cat((skip, self.act(self.norm(self.deconv(x)))), dim=1)


class HandSeg(nn.Module):
    """HandSeg with first-block width ``c``; ``act_layer`` is the encoder's leaky ReLU and
    ``dec_act_layer`` the plain ReLU of the bottleneck and decoder (as in Listing 1)."""

    def __init__(self, c: int = 8, in_channels: int = 1, num_classes: int = 3,
                 blocks: tuple[BlockSpec, ...] = HANDSEG_BLOCKS,
                 act_layer: Callable[[], nn.Module] = nn.LeakyReLU,
                 dec_act_layer: Callable[[], nn.Module] = nn.ReLU,
                 norm_layer: Callable[[int], nn.Module] = nn.BatchNorm2d):
        super().__init__()
        self.c = c
        self.num_classes = num_classes
        self.specs = blocks
        acts = {"leaky_relu": act_layer, "relu": dec_act_layer}

        def width(mult: int) -> int:
            return {IN: in_channels, OUT: num_classes}.get(mult, mult * c)

        layers = []
        for spec in blocks:
            cin, cout = width(spec.in_mult), width(spec.out_mult)
            norm = norm_layer if spec.norm else None
            if spec.kind == "down":
                layers.append(DownBlock(cin, cout, norm, acts[spec.act]))
            elif spec.kind == "up":
                layers.append(UpBlock(cin, cout, norm, acts[spec.act]))
            elif spec.kind == "head":
                layers.append(nn.ConvTranspose2d(cin, cout, kernel_size=4, stride=2, padding=1))
            else:
                raise ValueError(f"unknown block kind {spec.kind!r}")
        self.blocks = nn.ModuleList(layers)
        self.stride = 2 ** sum(s.kind == "down" for s in blocks)  # H and W must be multiples of this

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Checked eagerly only: under tracing (TorchScript / ONNX export) the shape is fixed anyway.
        if not torch.jit.is_tracing() and (x.shape[-1] % self.stride or x.shape[-2] % self.stride):
            raise ValueError(f"HandSeg input H, W must be multiples of {self.stride}, got {tuple(x.shape[-2:])}")
        saved: list[torch.Tensor] = []
        for spec, block in zip(self.specs, self.blocks, strict=True):
            if spec.kind == "up":
                x = block(x, saved[spec.skip])
            else:
                x = block(x)
            if spec.save:
                saved.append(x)
        return x


def build_handseg(c: int = 8, **kwargs) -> HandSeg:
    """Build HandSeg with first-block width ``c`` (registry builder)."""
    return HandSeg(c=c, **kwargs)


for _c in (8, 16, 32, 64):
    register_model(f"handseg-{_c}", build_handseg, input_shape=(1, 240, 320), task="seg",
                   description=f"HandSeg (thesis Listing 1), first-block width {_c}", c=_c)
