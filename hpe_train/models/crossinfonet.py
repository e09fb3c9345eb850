"""CrossInfoNet (Du et al., CVPR 2019) as the thesis reimplemented it (§5.3): the structure of the
authors' TensorFlow ``basenet2``, the reference CrossInfoMobileNet is measured against.

* Feature extraction: 5x5/2 conv 32 + 3x3/1 max-pool (48x48), four ResNet-v1 bottleneck stages
  (the stride sits in each stage's last unit, as TF-slim does) -> 64@24², 128@12², 256@6², 256@3²,
  and a feature pyramid (1x1 lateral convs, bilinear upsample + 1x1 merge conv, add) back to 24².
  The 24² level feeds a bottleneck + 3x3 conv head with 21 heatmaps; the 12² level is T.
* Feature refinement: palm and finger bottlenecks on T with heatmap heads (6, 15 maps at 24²),
  cross connections palm ++ (T - finger) and finger ++ (T - palm), a bottleneck and a 2x2
  max-pool -> 256@6² per branch.
* Regressor: per branch FC 1024 -> ReLU -> dropout -> FC 1024 -> ReLU -> dropout -> aux FC
  (18 / 45); the two 1024-wide features concatenated -> FC 63.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn
from torch.nn import functional as F

from hpe_train.models.blocks import ConvNormAct, ResNetBottleneck
from hpe_train.models.joints import FINGER_JOINTS, INPUT_SIZE, NUM_JOINTS, PALM_JOINTS
from hpe_train.models.registry import register_model

__all__ = ["CrossInfoNet", "CrossInfoNetConfig"]


@dataclass(frozen=True)
class StageSpec:
    """A ResNet-v1 stage: ``units`` bottlenecks of width ``base`` (output ``4 * base``); the last
    unit has ``stride``."""

    base: int
    units: int
    stride: int


@dataclass(frozen=True)
class CrossInfoNetConfig:
    """Architecture as data (TF ``basenet2`` widths); resolutions for a 96x96 input."""

    stem_chs: int = 32                              # 5x5/2 conv + 3x3/1 max-pool: 32x48x48
    #                  base units stride      stage output
    stages: tuple[StageSpec, ...] = (StageSpec(16, 3, 2),   # 64x24x24
                                     StageSpec(32, 4, 2),   # 128x12x12
                                     StageSpec(64, 6, 2),   # 256x6x6
                                     StageSpec(64, 3, 2))   # 256x3x3
    fpn_chs: int = 256          # width of every pyramid level
    bottleneck_mid: int = 128   # inner width of the head / refiner bottlenecks (out = fpn_chs)
    heatmap_chs: int = 256      # 1x1 conv width of the refiner heatmap heads
    fc_width: int = 1024
    dropout: float = 0.4        # the reference training script keeps 60 % of FC activations


class CrossInfoNet(nn.Module):
    """Input (B, 1, 96, 96) depth crop in [-1, 1]; returns the same output dict as
    :class:`hpe_train.models.crossinfomobilenet.CrossInfoMobileNet` (joints normalised by cube/2,
    heatmaps 24x24)."""

    def __init__(self, cfg: CrossInfoNetConfig | None = None):
        super().__init__()
        cfg = cfg or CrossInfoNetConfig()
        self.cfg = cfg
        self.stem = nn.Sequential(ConvNormAct(1, cfg.stem_chs, 5, 2), nn.MaxPool2d(3, 1, 1))
        stages, chs, in_chs = [], [], cfg.stem_chs
        for st in cfg.stages:
            units = []
            for u in range(st.units):
                stride = st.stride if u == st.units - 1 else 1
                units.append(ResNetBottleneck(in_chs, st.base, 4 * st.base, stride))
                in_chs = 4 * st.base
            stages.append(nn.Sequential(*units))
            chs.append(in_chs)
        self.stages = nn.ModuleList(stages)
        c = cfg.fpn_chs
        self.lateral = nn.ModuleList([ConvNormAct(ci, c, 1) for ci in chs])
        # merge[i] turns the upsampled coarser level into level i (none for the coarsest).
        self.merge = nn.ModuleList([ConvNormAct(c, c, 1, act_layer=None) for _ in chs[:-1]])
        mid = cfg.bottleneck_mid
        self.head = nn.Sequential(ResNetBottleneck(c, mid, c), nn.Conv2d(c, NUM_JOINTS, 3, padding=1))

        self.palm_b1 = ResNetBottleneck(c, mid, c)
        self.fing_b1 = ResNetBottleneck(c, mid, c)
        self.palm_hm = self._heatmap_head(c, cfg.heatmap_chs, len(PALM_JOINTS))
        self.fing_hm = self._heatmap_head(c, cfg.heatmap_chs, len(FINGER_JOINTS))
        self.palm_b2 = nn.Sequential(ResNetBottleneck(2 * c, mid, c), nn.MaxPool2d(2))
        self.fing_b2 = nn.Sequential(ResNetBottleneck(2 * c, mid, c), nn.MaxPool2d(2))

        flat = c * (INPUT_SIZE // 16) ** 2  # T is 12x12, pooled to 6x6
        self.palm_reg = self._regressor(flat, cfg.fc_width, cfg.dropout)
        self.fing_reg = self._regressor(flat, cfg.fc_width, cfg.dropout)
        self.palm_out = nn.Linear(cfg.fc_width, 3 * len(PALM_JOINTS))
        self.fing_out = nn.Linear(cfg.fc_width, 3 * len(FINGER_JOINTS))
        self.hand_fc = nn.Linear(2 * cfg.fc_width, 3 * NUM_JOINTS)

    @staticmethod
    def _heatmap_head(in_chs: int, width: int, n_maps: int) -> nn.Sequential:
        return nn.Sequential(ConvNormAct(in_chs, width, 1), nn.Conv2d(width, n_maps, 3, padding=1),
                             nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False))

    @staticmethod
    def _regressor(in_features: int, width: int, dropout: float) -> nn.Sequential:
        drop = (lambda: nn.Dropout(dropout)) if dropout > 0 else nn.Identity
        return nn.Sequential(nn.Flatten(1), nn.Linear(in_features, width), nn.ReLU(), drop(),
                             nn.Linear(width, width), nn.ReLU(), drop())

    def subnetworks(self) -> dict[str, list[nn.Module]]:
        """The three subnetworks as module lists (for per-part parameter/mult-add counts)."""
        return {
            "extractor": [self.stem, self.stages, self.lateral, self.merge, self.head],
            "refiner": [self.palm_b1, self.fing_b1, self.palm_hm, self.fing_hm, self.palm_b2, self.fing_b2],
            "regressor": [self.palm_reg, self.fing_reg, self.palm_out, self.fing_out, self.hand_fc],
        }

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        x = self.stem(x)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        # Top-down pyramid, coarsest (3x3) first; sizes are static so tracing fixes them.
        level = self.lateral[-1](feats[-1])
        levels = [level]
        for i in range(len(feats) - 2, -1, -1):
            lat = self.lateral[i](feats[i])
            up = F.interpolate(level, size=lat.shape[-2:], mode="bilinear", align_corners=False)
            level = self.merge[i](up) + lat
            levels.append(level)
        heatmaps = self.head(levels[-1])     # from the 24x24 level: 21x24x24
        t = levels[-2]                       # T: 256x12x12

        fp1 = self.palm_b1(t)
        ff1 = self.fing_b1(t)
        palm_hm = self.palm_hm(fp1)
        fing_hm = self.fing_hm(ff1)
        fp = self.palm_b2(torch.cat([fp1, t - ff1], dim=1))
        ff = self.fing_b2(torch.cat([ff1, t - fp1], dim=1))

        pf = self.palm_reg(fp)
        ffeat = self.fing_reg(ff)
        hand = self.hand_fc(torch.cat([pf, ffeat], dim=1))
        b = hand.shape[0]
        return {
            "joints": hand.reshape(b, NUM_JOINTS, 3),
            "palm_joints": self.palm_out(pf).reshape(b, len(PALM_JOINTS), 3),
            "finger_joints": self.fing_out(ffeat).reshape(b, len(FINGER_JOINTS), 3),
            "heatmaps": heatmaps,
            "palm_heatmaps": palm_hm,
            "finger_heatmaps": fing_hm,
        }


def build_crossinfonet(fc_width: int = 1024, dropout: float = 0.4, **overrides) -> CrossInfoNet:
    """Build the CrossInfoNet reference; ``overrides`` replace other :class:`CrossInfoNetConfig` fields."""
    return CrossInfoNet(replace(CrossInfoNetConfig(), fc_width=fc_width, dropout=dropout, **overrides))


register_model("crossinfonet", build_crossinfonet, (1, INPUT_SIZE, INPUT_SIZE), task="pose",
               description="CrossInfoNet reference (thesis §5.3, TF basenet2 structure), dropout 0.4",
               fc_width=1024, dropout=0.4)
