"""Stress conditions of the synthetic scenes: what real recordings do to a colour labeller.

Each condition is its own field of :class:`StressConfig`, off by default, so a scene can
combine any of them and each can be measured alone (``tools/bench/bench_ingest_f1.py``):

- exposure: a ramp of the camera's colour gain (auto exposure, a cloud, a lamp; + brightens,
  - darkens) and a sinusoidal flicker (mains light, exposure hunting);
- look-alike: a hand-sized object in the hand's depth range whose hue is 5-15 OpenCV units
  from one glove's, more saturated and brighter; static (a box on the table) or moving (a
  ball swinging in front of the body);
- a glove near skin hue (orange / tan glove next to skin and a wooden table);
- coloured sleeves: the sleeves' hue a few units from a glove's.

Each seed draws the condition's free values (offsets, which glove, frequencies) from ranges,
from its own random stream: a condition is a family of scenes, not one scene to tune to.
Colours are OpenCV HSV (H 0-180, S and V 0-255); lengths metres; times fractions of the
recording unless the name says seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

LOOKALIKE_KINDS = ("none", "static", "moving")


@dataclass(frozen=True)
class StressConfig:
    """The stress conditions of a scene (all off by default)."""

    exposure_ramp: float = 0.0  #: relative colour gain change over the ramp (+0.2: 20 % brighter at its end)
    exposure_ramp_at: tuple[float, float] = (0.2, 0.8)  #: ramp start and end, fractions of the recording
    flicker_amp: float = 0.0  #: relative amplitude of a sinusoidal colour gain flicker
    flicker_hz: tuple[float, float] = (2.0, 6.0)  #: the seed draws the flicker frequency from this range
    lookalike: str = "none"  #: "none", "static" or "moving"
    lookalike_hue_offset: tuple[float, float] = (5.0, 15.0)  #: |hue offset| from a glove, H units (sign random)
    lookalike_sv_gain: tuple[float, float] = (1.05, 1.25)  #: S and V of the object / the glove's
    lookalike_half_m: tuple[float, float] = (0.045, 0.07)  #: half size of the object
    glove_near_skin: float = 0.0  #: > 0: the LEFT glove's hue lies 0.5x-1x this many H units from the skin's
    sleeve_hue_offset: float = 0.0  #: > 0: the sleeves' hue lies 0.6x-1x this many H units from a glove's

    def __post_init__(self) -> None:
        if self.lookalike not in LOOKALIKE_KINDS:
            raise ValueError(f"lookalike must be one of {', '.join(LOOKALIKE_KINDS)}, got {self.lookalike!r}")
        a, b = self.exposure_ramp_at
        if not 0 <= a < b <= 1:
            raise ValueError(f"exposure_ramp_at must satisfy 0 <= start < end <= 1, got {self.exposure_ramp_at}")
        if not -0.9 < self.exposure_ramp < 3 or not 0 <= self.flicker_amp < 0.9:
            raise ValueError("exposure_ramp must be in (-0.9, 3) and flicker_amp in [0, 0.9)")

    @property
    def active(self) -> bool:
        return self != StressConfig()


def parse_stress(text: str, base: StressConfig = StressConfig()) -> StressConfig:
    """``base`` with the ``key=value,key=value`` overrides of ``text`` (``glovelabel synth
    --stress``): numbers, or ``lo:hi`` for a range, or a look-alike kind. ValueError naming
    the key when unknown or malformed."""
    kinds = {f.name: f for f in fields(StressConfig)}
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, val = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in kinds:
            raise ValueError(f"--stress: unknown or malformed item {item!r} (keys: {', '.join(kinds)})")
        try:
            if key == "lookalike":
                out[key] = val.strip()
            elif isinstance(getattr(base, key), tuple):
                lo, _, hi = val.partition(":")
                out[key] = (float(lo), float(hi or lo))
            else:
                out[key] = float(val)
        except ValueError:
            raise ValueError(f"--stress: {key} needs a number (or lo:hi for a range), got {val!r}") from None
    return replace(base, **out)


def gain_track(cfg: StressConfig, n_frames: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(n_frames,) relative colour gain of the exposure ramp times the flicker (1 = unchanged)."""
    t = np.arange(n_frames) / max(1, n_frames - 1)
    a, b = cfg.exposure_ramp_at
    ramp = 1.0 + cfg.exposure_ramp * np.clip((t - a) / (b - a), 0.0, 1.0)
    hz = rng.uniform(*cfg.flicker_hz)
    phase = rng.uniform(0, 2 * np.pi)
    flicker = 1.0 + cfg.flicker_amp * np.sin(2 * np.pi * hz * np.arange(n_frames) / fps + phase)
    return ramp * flicker


def near_hue(rng: np.random.Generator, hue: float, offset: tuple[float, float]) -> float:
    """A hue ``offset[0]``..``offset[1]`` H units from ``hue``, on a random side (0-180)."""
    return (hue + rng.choice((-1.0, 1.0)) * rng.uniform(*offset)) % 180.0


@dataclass(frozen=True)
class Lookalike:
    """The look-alike object of one recording: which glove it mimics, its HSV, size and path."""

    glove: str  #: "left" or "right"
    hsv: tuple[float, float, float]
    half_m: float
    centre: tuple[float, float, float]  #: metres, camera space (the static position / the path's centre)
    moving: bool
    amplitude_m: tuple[float, float]  #: x, y amplitude of the moving path
    hz: float
    phase: float

    def centre_at(self, t_s: float) -> np.ndarray:
        """The object's centre (metres) at time ``t_s`` seconds."""
        c = np.asarray(self.centre, np.float64)
        if not self.moving:
            return c
        w = 2 * np.pi * self.hz * t_s + self.phase
        return c + np.array([self.amplitude_m[0] * np.sin(w), self.amplitude_m[1] * np.sin(2 * w), 0.0])


def make_lookalike(cfg: StressConfig, rng: np.random.Generator, gloves: dict, table_y: float,
                   body_z: float) -> Lookalike | None:
    """The look-alike of ``cfg`` (None when off): hue ``lookalike_hue_offset`` from a random
    glove's (``gloves``: side -> HSV), S and V times ``lookalike_sv_gain``; a static one sits
    on the table (``table_y`` metres below the camera), a moving one swings in front of the
    body (``body_z`` metres), both inside the depth range."""
    if cfg.lookalike == "none":
        return None
    side = str(rng.choice(("left", "right")))
    h, s, v = gloves[side]
    g = rng.uniform(*cfg.lookalike_sv_gain)
    hsv = (near_hue(rng, h, cfg.lookalike_hue_offset), min(255.0, s * g), min(255.0, v * g))
    half = float(rng.uniform(*cfg.lookalike_half_m))
    moving = cfg.lookalike == "moving"
    if moving:
        z = rng.uniform(0.55, max(0.6, body_z - 0.25))
        centre = (rng.uniform(-0.15, 0.15) * z, rng.uniform(-0.05, 0.15), z)
    else:
        z = rng.uniform(0.75, 1.0)
        centre = (rng.choice((-1.0, 1.0)) * rng.uniform(0.1, 0.3) * z, table_y - half, z)
    return Lookalike(side, hsv, half, centre, moving, (rng.uniform(0.08, 0.15), rng.uniform(0.03, 0.06)),
                     float(rng.uniform(0.3, 0.8)), float(rng.uniform(0, 2 * np.pi)))
