"""Local refinement after PSO: Levenberg-Marquardt on the penalty (the gradient route §4.5
suggests).

The data term is an L1 mean, so each iteration linearises it as iteratively reweighted
least squares: residual ``r_i = sqrt(500 w / (N max(|d0_i|, 0.5 mm))) d_i`` (its squares
match the mean |d| and its gradient at the current distances ``d0``). The smoothness and
intersection terms enter as their own residuals; the silhouette term (a look-up, not
differentiable) does not, but every step is accepted only if the exact full penalty
(all terms, every cone) decreases. The Jacobian is by forward differences, evaluated as one
batch of 27 poses. The [0, 1] parameters are clipped after each step.
"""

from __future__ import annotations

import numpy as np

from glovelabel.synth.hand import N_DOF
from hpe_train.fit.model import clip_thetas
from hpe_train.fit.penalty import Objective

_STEP = np.r_[np.full(3, 2e-4), np.full(N_DOF - 3, 2e-3)]
_FLOOR_M = 5e-4


def _residuals(obj: Objective, thetas: np.ndarray, cand: np.ndarray, weights_i: np.ndarray) -> np.ndarray:
    """(P, R) residual vectors of (P, 26) parameters."""
    m, w = obj.model, obj.weights
    posed = m.pose(thetas)
    parts = [m.sdf(obj.points, posed, cand) * weights_i[None]]
    if w.smooth and obj.prev is not None:
        parts.append(np.sqrt(w.smooth) * obj.smooth_terms(posed.thetas))
    if w.intersection:
        parts.append(np.sqrt(w.intersection) * obj.overlaps_mm(posed))
    return np.concatenate(parts, axis=1)


def refine(obj: Objective, theta, iterations: int = 5, damping: float = 1e-3) -> tuple[np.ndarray, float]:
    """Up to ``iterations`` LM steps from ``theta``; returns (theta (26,), exact penalty)."""
    t = clip_thetas(theta)[0]
    f = float(obj(t[None])[0])
    lam = damping
    n = len(obj.points)
    for _ in range(iterations):
        posed = obj.model.pose(t[None])
        cand = obj.model.nearest_cones(obj.points, posed, min(obj.k_cand, 15))
        d0 = obj.model.sdf(obj.points, posed, cand)[0]
        wi = np.sqrt(500.0 * obj.weights.data / (n * np.maximum(np.abs(d0), _FLOOR_M)))
        batch = np.repeat(t[None], N_DOF + 1, axis=0)
        batch[1:] += np.diag(_STEP)
        # Step down instead of up at the upper bound, so the difference stays inside [0, 1].
        up = np.flatnonzero((np.arange(N_DOF) >= 3) & (t + _STEP > 1.0))
        batch[1 + up, up] = t[up] - _STEP[up]
        step = np.where(np.isin(np.arange(N_DOF), up), -_STEP, _STEP)
        res = _residuals(obj, batch, cand, wi)
        r0 = res[0]
        J = ((res[1:] - r0[None]) / step[:, None]).T          # (R, 26)
        A, g = J.T @ J, J.T @ r0
        improved = False
        for _try in range(4):
            delta = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-9), -g)
            cand_t = clip_thetas(t + delta)[0]
            fc = float(obj(cand_t[None])[0])
            if fc < f:
                t, f, lam, improved = cand_t, fc, lam * 0.3, True
                break
            lam *= 10.0
        if not improved:
            break
    return t, f
