"""Undo and redo: a step is one user action (a stroke, a fill, a verdict, a carried edit over
N frames), stored as the before and after state of every frame it touched. Unlimited, and
kept across frame changes: undoing a step made on another frame goes back to that frame.
Label maps are kept zlib-compressed (a 640x480 map: a few kB), so thousands of steps fit."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FrameRef:
    """A frame of the review: shard number (in the session's shard list) and frame index in it."""

    shard: int
    index: int


@dataclass(frozen=True)
class Packed:
    """A compressed HxW uint8 label map."""

    data: bytes
    shape: tuple[int, int]

    @classmethod
    def of(cls, labels: np.ndarray) -> "Packed":
        return cls(zlib.compress(np.ascontiguousarray(labels, np.uint8).data, 1), labels.shape)

    def unpack(self) -> np.ndarray:
        return np.frombuffer(zlib.decompress(self.data), np.uint8).reshape(self.shape).copy()


@dataclass(frozen=True)
class FrameState:
    """One frame's reviewable state: labels (None: unchanged by the step), status, reason."""

    labels: Packed | None
    status: int
    reason: int
    auto: bool = False


@dataclass(frozen=True)
class Change:
    ref: FrameRef
    before: FrameState
    after: FrameState


@dataclass
class Step:
    """One undoable action: its ``name`` ("brush", "accept", "carry to 5 frames", ...) and changes."""

    name: str
    changes: list[Change] = field(default_factory=list)


class History:
    """The undo and redo stacks."""

    def __init__(self):
        self._undo: list[Step] = []
        self._redo: list[Step] = []

    def push(self, step: Step) -> None:
        if step.changes:
            self._undo.append(step)
            self._redo.clear()

    def pop_undo(self) -> Step | None:
        if not self._undo:
            return None
        step = self._undo.pop()
        self._redo.append(step)
        return step

    def pop_redo(self) -> Step | None:
        if not self._redo:
            return None
        step = self._redo.pop()
        self._undo.append(step)
        return step

    @property
    def can_undo(self) -> int:
        return len(self._undo)

    @property
    def can_redo(self) -> int:
        return len(self._redo)
