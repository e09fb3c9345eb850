"""CrossInfoMobileNet (thesis §6.3, Figure 18): CrossInfoNet's three subnetworks rebuilt from
MobileNetV3 blocks.

* Feature Extractor: MobileNetV3-Small stem + 11 bottlenecks on the 96x96 crop, three
  upscale-convolve-concatenate blocks using the skips B11 -> B8 -> B3 -> B1 (U-Net style), giving
  F_E 168x12x12, and an auxiliary head (bottleneck + 3x3 conv) with 21 heatmaps at 24x24.
* Feature Refiner: a palm and a finger branch, each a bottleneck on F_E (F_P1 / F_F1), a heatmap
  sub-branch (6 / 15 maps at 24x24), the cross connection F_P1 ++ (F_E - F_F1) and
  F_F1 ++ (F_E - F_P1), two bottlenecks and a 2x2 max-pool -> 168x6x6 per branch.
* Joint Regressor: per branch flatten 6048 -> FC n -> H-Swish -> FC n -> H-Swish -> aux FC
  (6x3 / 15x3); both n-wide features concatenated -> FC -> 21x3.

Widths the thesis leaves open were chosen to reproduce its Table 3 parameter and mult-add
counts; docs/adr/0005-pose-network-unspecified-layers.md records each choice and the arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn

from glovelabel.errors import ConfigError
from hpe_train.models.blocks import BneckSpec, ConvNormAct, InvertedResidual, build_bnecks
from hpe_train.models.joints import FINGER_JOINTS, INPUT_SIZE, NUM_JOINTS, PALM_JOINTS
from hpe_train.models.registry import register_model

__all__ = ["CrossInfoMobileNet", "CrossInfoMobileNetConfig", "FINGER_JOINTS", "PALM_JOINTS"]

S = BneckSpec
# MobileNetV3-Small's bottlenecks (Howard et al. 2019, Table 2) on a 1x96x96 crop, after the
# 3x3/2 16-channel H-Swish stem (16x48x48).
#          k  exp  out  SE     act  s     block: output
MOBILENETV3_SMALL = (
    S(3, 16, 16, True, "RE", 2),    # B1:  16x24x24  (skip)
    S(3, 72, 24, False, "RE", 2),   # B2:  24x12x12
    S(3, 88, 24, False, "RE", 1),   # B3:  24x12x12  (skip)
    S(5, 96, 40, True, "HS", 2),    # B4:  40x6x6
    S(5, 240, 40, True, "HS", 1),   # B5:  40x6x6
    S(5, 240, 40, True, "HS", 1),   # B6:  40x6x6
    S(5, 120, 48, True, "HS", 1),   # B7:  48x6x6
    S(5, 144, 48, True, "HS", 1),   # B8:  48x6x6    (skip)
    S(5, 288, 96, True, "HS", 2),   # B9:  96x3x3
    S(5, 576, 96, True, "HS", 1),   # B10: 96x3x3
    S(5, 576, 96, True, "HS", 1),   # B11: 96x3x3    (decoder input)
)
SKIPS = (0, 2, 7, 10)  # indices of B1, B3, B8, B11 in MOBILENETV3_SMALL


@dataclass(frozen=True)
class CrossInfoMobileNetConfig:
    """Architecture as data. Channel counts are per 96x96 input; resolutions in the comments."""

    stem_chs: int = 16
    backbone: tuple[BneckSpec, ...] = MOBILENETV3_SMALL
    # Output channels of the 1x1 conv in each upscale-convolve-concatenate block:
    # U1 up(B11) 6x6 -> 48, ++B8 -> 96x6x6; U2 12x12 -> 144, ++B3 -> F_E 168x12x12;
    # U3 up(F_E) 24x24 -> 96, ++B1 -> 112x24x24 (input of the heatmap head).
    up_chs: tuple[int, int, int] = (48, 144, 96)
    # Extractor heatmap head at 24x24: residual bottleneck 112 -> 288 -> 112, then 3x3 conv -> 21.
    head: BneckSpec = S(5, 288, 112, False, "HS", 1)
    # Refiner bottlenecks at 12x12; widths keep F_E's 168 channels so F_E - F_P1 is defined.
    refine_first: BneckSpec = S(5, 384, 168, False, "HS", 1)                 # F_P1 / F_F1: 168x12x12
    refine_after_cross: tuple[BneckSpec, ...] = (S(5, 384, 168, False, "HS", 1),   # 336 -> 168x12x12
                                                 S(5, 384, 168, False, "HS", 1))   # 168x12x12
    heatmap_chs: int = 256      # 1x1 conv width of the refiner heatmap sub-branches (as CrossInfoNet)
    fc_width: int = 640         # n, the Joint Regressor's FC width (Table 3 varies it)
    dropout: float = 0.0        # after each hidden FC of the regressor; the final model uses none


class UpConvCat(nn.Module):
    """Decoder block: 2x bilinear upscale, 1x1 conv + BN + H-Swish, concatenate the skip."""

    def __init__(self, in_chs: int, out_chs: int, act_layer=nn.Hardswish, norm_layer=nn.BatchNorm2d):
        super().__init__()
        self.up = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        self.conv = ConvNormAct(in_chs, out_chs, 1, norm_layer=norm_layer, act_layer=act_layer)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.conv(self.up(x)), skip], dim=1)


class HeatmapBranch(nn.Module):
    """Refiner heatmap sub-branch kept as in CrossInfoNet: 1x1 conv + BN + ReLU, 3x3 conv to
    ``n_maps`` at 12x12, 2x bilinear upscale to 24x24."""

    def __init__(self, in_chs: int, width: int, n_maps: int):
        super().__init__()
        self.conv1 = ConvNormAct(in_chs, width, 1, act_layer=nn.ReLU)
        self.conv2 = nn.Conv2d(width, n_maps, 3, padding=1)
        self.up = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.up(self.conv2(self.conv1(x)))


class RegressorBranch(nn.Module):
    """Flatten -> (FC n -> H-Swish -> dropout) x 2; returns the n-wide feature and the aux joints."""

    def __init__(self, in_features: int, width: int, n_joints: int, dropout: float):
        super().__init__()
        drop = (lambda: nn.Dropout(dropout)) if dropout > 0 else nn.Identity
        self.features = nn.Sequential(nn.Flatten(1), nn.Linear(in_features, width), nn.Hardswish(), drop(),
                                      nn.Linear(width, width), nn.Hardswish(), drop())
        self.aux = nn.Linear(width, n_joints * 3)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f = self.features(x)
        return f, self.aux(f)


class CrossInfoMobileNet(nn.Module):
    """Input (B, 1, 96, 96) depth crop in [-1, 1]. Output dict: ``joints`` (B, 21, 3),
    ``palm_joints`` (B, 6, 3), ``finger_joints`` (B, 15, 3) in cube/2-normalised camera space
    (MSRA order), and ``heatmaps`` (B, 21, 24, 24), ``palm_heatmaps`` (B, 6, 24, 24),
    ``finger_heatmaps`` (B, 15, 24, 24)."""

    def __init__(self, cfg: CrossInfoMobileNetConfig | None = None):
        super().__init__()
        cfg = cfg or CrossInfoMobileNetConfig()
        self.cfg = cfg
        bb = cfg.backbone
        self.stem = ConvNormAct(1, cfg.stem_chs, 3, 2, act_layer=nn.Hardswish)
        blocks = build_bnecks(cfg.stem_chs, bb)
        # Split at the skips so forward needs no per-block bookkeeping.
        s1, s3, s8, s11 = SKIPS
        self.enc1 = nn.Sequential(*blocks[: s1 + 1])
        self.enc2 = nn.Sequential(*blocks[s1 + 1: s3 + 1])
        self.enc3 = nn.Sequential(*blocks[s3 + 1: s8 + 1])
        self.enc4 = nn.Sequential(*blocks[s8 + 1: s11 + 1])
        c1, c3, c8, c11 = (bb[i].out for i in SKIPS)
        u1, u2, u3 = cfg.up_chs
        self.up1 = UpConvCat(c11, u1)          # 6x6
        self.up2 = UpConvCat(u1 + c8, u2)      # 12x12 -> F_E
        fe = u2 + c3
        self.fe_chs = fe
        self.up3 = UpConvCat(fe, u3)           # 24x24
        head_in = u3 + c1
        self.head = nn.Sequential(*build_bnecks(head_in, [cfg.head]),
                                  nn.Conv2d(cfg.head.out, NUM_JOINTS, 3, padding=1))

        if cfg.refine_first.out != fe:
            raise ConfigError(f"refine_first.out is {cfg.refine_first.out} but must equal F_E's {fe} channels "
                              "(the cross connection computes F_E - F_P1)")
        self.palm_b1 = self._bneck(fe, cfg.refine_first)
        self.fing_b1 = self._bneck(fe, cfg.refine_first)
        self.palm_hm = HeatmapBranch(fe, cfg.heatmap_chs, len(PALM_JOINTS))
        self.fing_hm = HeatmapBranch(fe, cfg.heatmap_chs, len(FINGER_JOINTS))
        cross_in = cfg.refine_first.out + fe
        self.palm_b2 = nn.Sequential(*build_bnecks(cross_in, cfg.refine_after_cross), nn.MaxPool2d(2))
        self.fing_b2 = nn.Sequential(*build_bnecks(cross_in, cfg.refine_after_cross), nn.MaxPool2d(2))

        # F_E is at 1/8 of the input (12x12); the refiner's 2x2 max-pool halves it to 6x6.
        flat = cfg.refine_after_cross[-1].out * (INPUT_SIZE // 16) ** 2
        self.palm_reg = RegressorBranch(flat, cfg.fc_width, len(PALM_JOINTS), cfg.dropout)
        self.fing_reg = RegressorBranch(flat, cfg.fc_width, len(FINGER_JOINTS), cfg.dropout)
        self.hand_fc = nn.Linear(2 * cfg.fc_width, NUM_JOINTS * 3)

    @staticmethod
    def _bneck(in_chs: int, spec: BneckSpec) -> InvertedResidual:
        return build_bnecks(in_chs, [spec])[0]

    def subnetworks(self) -> dict[str, list[nn.Module]]:
        """The thesis's three subnetworks as module lists (for per-part parameter/mult-add counts)."""
        return {
            "extractor": [self.stem, self.enc1, self.enc2, self.enc3, self.enc4, self.up1, self.up2, self.up3,
                          self.head],
            "refiner": [self.palm_b1, self.fing_b1, self.palm_hm, self.fing_hm, self.palm_b2, self.fing_b2],
            "regressor": [self.palm_reg, self.fing_reg, self.hand_fc],
        }

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        b1 = self.enc1(self.stem(x))          # 16x24x24
        b3 = self.enc2(b1)                    # 24x12x12
        b8 = self.enc3(b3)                    # 48x6x6
        b11 = self.enc4(b8)                   # 96x3x3
        d6 = self.up1(b11, b8)                # 96x6x6
        fe = self.up2(d6, b3)                 # F_E 168x12x12
        heatmaps = self.head(self.up3(fe, b1))  # 21x24x24

        fp1 = self.palm_b1(fe)
        ff1 = self.fing_b1(fe)
        palm_hm = self.palm_hm(fp1)
        fing_hm = self.fing_hm(ff1)
        # Cross connection: each branch also sees what the other branch did not explain.
        fp = self.palm_b2(torch.cat([fp1, fe - ff1], dim=1))   # 168x6x6
        ff = self.fing_b2(torch.cat([ff1, fe - fp1], dim=1))   # 168x6x6

        pf, palm = self.palm_reg(fp)
        ffeat, fing = self.fing_reg(ff)
        hand = self.hand_fc(torch.cat([pf, ffeat], dim=1))
        b = x.shape[0]
        return {
            "joints": hand.reshape(b, NUM_JOINTS, 3),
            "palm_joints": palm.reshape(b, len(PALM_JOINTS), 3),
            "finger_joints": fing.reshape(b, len(FINGER_JOINTS), 3),
            "heatmaps": heatmaps,
            "palm_heatmaps": palm_hm,
            "finger_heatmaps": fing_hm,
        }


def build_crossinfomobilenet(fc_width: int = 640, dropout: float = 0.0, **overrides) -> CrossInfoMobileNet:
    """Build CrossInfoMobileNet with regressor width ``fc_width`` and regressor ``dropout``;
    ``overrides`` replace other :class:`CrossInfoMobileNetConfig` fields."""
    return CrossInfoMobileNet(replace(CrossInfoMobileNetConfig(), fc_width=fc_width, dropout=dropout,
                                      **overrides))


_INPUT = (1, INPUT_SIZE, INPUT_SIZE)
register_model("crossinfomobilenet-640", build_crossinfomobilenet, _INPUT, task="pose",
               description="CrossInfoMobileNet, final model (thesis §6.3): n=640, no dropout",
               fc_width=640, dropout=0.0)
for _n in (1024, 512, 128, 64):
    register_model(f"crossinfomobilenet-{_n}", build_crossinfomobilenet, _INPUT, task="pose",
                   description=f"CrossInfoMobileNet with regressor width n={_n} (Table 3)",
                   fc_width=_n, dropout=0.0)
for _p in (0.4, 0.6):
    register_model(f"crossinfomobilenet-640-d{_p}", build_crossinfomobilenet, _INPUT, task="pose",
                   description=f"CrossInfoMobileNet n=640 with dropout p={_p} in the regressor (Table 3)",
                   fc_width=640, dropout=_p)
