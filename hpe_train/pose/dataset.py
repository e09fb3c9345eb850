"""Torch dataset of normalised 96x96 crops with joint targets and heatmaps, from pose shards.

Each item is a dict of numpy arrays (the default collate turns them into tensors):
``depth`` (1, 96, 96) float32 in [-1, 1]; ``joints`` (21, 3) float32 normalised by cube/2;
``crop_px`` (21, 2) float32 crop pixels of the joints (the training loop builds the heatmaps
from them on its device); ``heatmaps`` (21, 24, 24) only with ``with_heatmaps``; ``joints_mm`` (21, 3) float32 ground truth in camera mm;
``com_mm`` (3,) and ``cube_mm`` () of the crop (needed to map predictions back to mm);
``subject`` (int index into ``subjects``) and ``index`` (global sample number).
"""

from __future__ import annotations

import numpy as np

from hpe_train.pose.augment import AugmentConfig, sample_augmentation
from hpe_train.pose.heatmaps import make_heatmaps
from hpe_train.pose.preprocess import CUBE_MM, crop_depth
from hpe_train.pose.shards import PoseShard


class PoseCropDataset:
    """Crops of the frames of ``shards`` (list of :class:`PoseShard`), optionally augmented.

    Augmentation is drawn from a generator seeded by (seed, epoch, index), so a sample's
    augmentation does not depend on the worker that loads it; call :meth:`set_epoch` each epoch.
    """

    def __init__(self, shards: list[PoseShard], *, augment: bool = False, cube_mm: float = CUBE_MM,
                 seed: int = 0, aug: AugmentConfig = AugmentConfig(), with_heatmaps: bool = False):
        if not shards:
            raise ValueError("no shards")
        self.shards = list(shards)
        self.subjects = [s.subject for s in self.shards]
        self.augment = augment
        self.cube_mm = float(cube_mm)
        self.seed = int(seed)
        self.aug = aug
        self.with_heatmaps = with_heatmaps
        self.epoch = 0
        sizes = np.array([len(s) for s in self.shards])
        self._offsets = np.concatenate([[0], np.cumsum(sizes)])
        self._shard_of = np.repeat(np.arange(len(self.shards)), sizes)

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def locate(self, index: int) -> tuple[int, int]:
        """Global sample index -> (shard number, frame inside that shard)."""
        s = int(self._shard_of[index])
        return s, int(index - self._offsets[s])

    def joints_mm(self) -> np.ndarray:
        """All ground-truth joints (N, 21, 3) mm in dataset order."""
        return np.concatenate([s.joints for s in self.shards])

    def coms_mm(self) -> np.ndarray:
        """All stored centres of mass (N, 3) mm in dataset order."""
        return np.concatenate([s.com for s in self.shards])

    def __getitem__(self, index: int) -> dict:
        si, fi = self.locate(index)
        shard = self.shards[si]
        depth = shard.depth_raw(fi)
        com = shard.com[fi].astype(np.float64)
        cube, angle = self.cube_mm, 0.0
        if self.augment:
            rng = np.random.default_rng((self.seed, self.epoch, index))
            a = sample_augmentation(rng, self.aug)
            com = com + np.asarray(a.offset_mm)
            cube *= a.scale
            angle = a.angle_deg
        img, info = crop_depth(depth, com, shard.intrinsics, cube, angle, unit_mm=shard.depth_unit_m * 1000.0)
        joints = shard.joints[fi]
        q = info.crop_px(joints)
        item = {
            "depth": img[None],
            "joints": info.to_normalised(joints),
            "crop_px": q.astype(np.float32),
            "joints_mm": joints.astype(np.float32),
            "com_mm": com.astype(np.float32),
            "cube_mm": np.float32(cube),
            "subject": si,
            "index": index,
        }
        if self.with_heatmaps:
            item["heatmaps"] = make_heatmaps(q)
        return item
