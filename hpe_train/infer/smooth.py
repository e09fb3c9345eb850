"""Optional temporal smoothing of joints: the One Euro filter (Casiez, Roussel, Vogel, CHI 2012).

A low-pass filter whose cut-off rises with speed: still hands lose their jitter, fast hands
keep little lag. Units: time in seconds, positions in millimetres, cut-offs in Hz, ``beta`` in
Hz per (mm/s). Off by default in the demo (``--smooth``); one filter per hand side, reset
when that hand is missing for a frame (the next detection starts fresh).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _alpha(cutoff_hz: float, dt_s: float) -> float:
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt_s)


@dataclass
class OneEuroFilter:
    """Filter an array-valued signal (any shape) sampled at increasing times.

    ``min_cutoff_hz`` sets the smoothing of a still signal (lower: smoother), ``beta`` how fast
    the cut-off grows with speed (higher: less lag), ``d_cutoff_hz`` the derivative's filter."""

    min_cutoff_hz: float = 1.0
    beta: float = 0.01
    d_cutoff_hz: float = 1.0

    def __post_init__(self):
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next sample passes unchanged."""
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    def __call__(self, x: np.ndarray, t_s: float) -> np.ndarray:
        """The filtered value of sample ``x`` taken at time ``t_s`` seconds."""
        x = np.asarray(x, np.float64)
        if self._x is None or self._t is None or t_s <= self._t:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), float(t_s)
            return x.copy()
        dt = float(t_s) - self._t
        dx = (x - self._x) / dt
        a_d = _alpha(self.d_cutoff_hz, dt)
        self._dx = a_d * dx + (1 - a_d) * self._dx
        # One cut-off per element from its own speed (per joint coordinate).
        cutoff = self.min_cutoff_hz + self.beta * np.abs(self._dx)
        tau = 1.0 / (2.0 * np.pi * cutoff)
        a = 1.0 / (1.0 + tau / dt)
        self._x = a * x + (1 - a) * self._x
        self._t = float(t_s)
        return self._x.copy()


class HandSmoother:
    """One :class:`OneEuroFilter` per hand side over a sequence of frames."""

    def __init__(self, min_cutoff_hz: float = 1.0, beta: float = 0.01):
        self.filters = {s: OneEuroFilter(min_cutoff_hz, beta) for s in ("left", "right")}

    def __call__(self, side: str, joints_mm: np.ndarray | None, t_s: float) -> np.ndarray | None:
        """Smoothed (21, 3) mm, or None (and a reset) when the hand is missing."""
        f = self.filters[side]
        if joints_mm is None:
            f.reset()
            return None
        return f(joints_mm, t_s)
