"""Particle swarm optimisation with sequential partial optimisation (thesis §4.5, §4.7).

A schedule is data: a tuple of :class:`Stage` (name, parameter indices, iterations,
particles) run in order, each optimising only its indices with the others frozen at the best
values so far. Particle 0 of every stage is the current parameter vector itself (the
previous frame's fit, §4.5); the others start uniform within ``radius`` of it (``[0, 1]``
parameters) or ``position_radius_m`` (the position, metres in model space), clipped to
[0, 1]. Updates are the constricted global-best PSO of Clerc and Kennedy (the usual
choice of the PSO literature the thesis builds on): ``v = w v + c1 r1 (pbest - x) + c2 r2
(gbest - x)``, ``|v|`` capped at twice the start radius. Deterministic given the
``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glovelabel.synth.hand import N_DOF

_FINGER_INDEX = {"index": 0, "middle": 1, "ring": 2, "little": 3, "thumb": 4}


def finger_indices(name: str) -> tuple[int, ...]:
    """The four parameter indices of one finger (MSRA finger order, see hand.py)."""
    f = _FINGER_INDEX[name]
    return tuple(range(6 + 4 * f, 10 + 4 * f))


@dataclass(frozen=True)
class Stage:
    """One partial optimisation: ``indices`` of theta, ``iterations`` x ``particles``."""

    name: str
    indices: tuple[int, ...]
    iterations: int
    particles: int


def thesis_schedule(iterations: int = 20, rigid_particles: int = 10, finger_particles: int = 15,
                    all_iterations: int = 20, all_particles: int = 15) -> tuple[Stage, ...]:
    """§4.5's order: position, rotation, thumb, index, middle, ring, little, then all 26.

    §4.7 gives 20 x 10 for position and rotation and 20 x 15 per finger; it gives no budget
    for the final all-parameter stage, for which 20 x 15 is our choice.
    """
    stages = [Stage("position", (0, 1, 2), iterations, rigid_particles),
              Stage("rotation", (3, 4, 5), iterations, rigid_particles)]
    stages += [Stage(f, finger_indices(f), iterations, finger_particles)
                for f in ("thumb", "index", "middle", "ring", "little")]
    if all_iterations > 0:
        stages.append(Stage("all", tuple(range(N_DOF)), all_iterations, all_particles))
    return tuple(stages)


THESIS_SCHEDULE = thesis_schedule()


@dataclass(frozen=True)
class PSOParams:
    """Meta-parameters. ``radius`` (0.3, §4.5) for the [0, 1] parameters; the position's is
    ``position_radius_m`` (model-space metres, i.e. of the default-size hand)."""

    radius: float = 0.3
    position_radius_m: float = 0.03
    inertia: float = 0.7298
    cognitive: float = 1.49618
    social: float = 1.49618


def _radii(indices: np.ndarray, params: PSOParams) -> np.ndarray:
    return np.where(indices < 3, params.position_radius_m, params.radius)


def _clip(x: np.ndarray, indices: np.ndarray) -> np.ndarray:
    bounded = indices >= 3
    x[:, bounded] = np.clip(x[:, bounded], 0.0, 1.0)
    return x


def pso_stage(evaluate, theta: np.ndarray, stage: Stage, params: PSOParams,
              rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Run one stage. ``evaluate`` maps (P, 26) parameters to (P,) penalties.

    Returns (best theta (26,), its penalty)."""
    idx = np.asarray(stage.indices, dtype=np.intp)
    n, d = max(1, stage.particles), len(idx)
    r = _radii(idx, params)
    x0 = theta[idx]
    x = _clip(x0 + rng.uniform(-1.0, 1.0, (n, d)) * r, idx)
    x[0] = x0
    v = np.zeros((n, d))
    full = np.repeat(theta[None], n, axis=0)

    def score(xs):
        full[:, idx] = xs
        return evaluate(full)

    f = score(x)
    pbest, pf = x.copy(), f.copy()
    g = int(np.argmin(pf))
    vmax = 2.0 * r
    for _ in range(stage.iterations):
        r1, r2 = rng.random((n, d)), rng.random((n, d))
        v = params.inertia * v + params.cognitive * r1 * (pbest - x) + params.social * r2 * (pbest[g] - x)
        v = np.clip(v, -vmax, vmax)
        x = _clip(x + v, idx)
        f = score(x)
        better = f < pf
        pbest[better], pf[better] = x[better], f[better]
        g = int(np.argmin(pf))
    out = theta.copy()
    out[idx] = pbest[g]
    return out, float(pf[g])


def run_schedule(objective, theta: np.ndarray, schedule, params: PSOParams,
                 rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Run every stage of ``schedule`` in order on ``objective`` (``penalty.Objective``)."""
    t = np.asarray(theta, dtype=np.float64).copy()
    t[3:] = np.clip(t[3:], 0.0, 1.0)
    value = float("inf")
    for stage in schedule:
        t, value = pso_stage(objective.stage(t, stage.indices), t, stage, params, rng)
    return t, value
