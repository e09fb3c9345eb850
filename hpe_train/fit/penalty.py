"""The fitting objective: thesis eq. (6) plus the terms §4.4 names as missing.

All terms are in millimetres (or mm^2) so their weights compare:

- ``data``: eq. (6), ``1000 * mean_i |sdHand(C, L_i)|`` over the cloud (metres -> mm).
- ``intersection``: self-intersection between fingers. Each phalanx carries two spheres (its
  middle and its distal end, radii interpolated); for every pair on different fingers the
  overlap ``max(0, r_i + r_j - |c_i - c_j| - 1 mm)`` is squared and summed (mm^2). The
  proximal ends (knuckles) are left out: neighbouring knuckles touch at rest.
- ``smooth``: time-wise smoothness, ``sum_k ((C_k - C_k^{t-1}) / s_k)^2`` with s = 5 cm for
  the position and 1 for the [0, 1] parameters (0 on the first frame of a sequence).
- ``silhouette``: keeps the model inside the observed silhouette: the same 30 sphere centres
  plus the 6 palm joints are projected into the mask and the mean distance (mm at their
  depth) from each to the nearest hand pixel is added.

The cloud lives in *model space*: camera metres, mirrored (x -> -x) for a right hand and
divided by the hand's scale (``cloud.py``). :meth:`Objective.stage` evaluates many particles
that differ only in some parameters: every point keeps the K cones nearest to it at the
stage's start pose (a min over fewer cones, never below the exact value and equal to it
where the nearest cone is kept), and for a finger stage only points whose list holds a cone
of a moving finger are re-evaluated, the rest keep their start value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glovelabel.synth.hand import N_CONES, N_DOF, PALM_JOINTS, smin
from hpe_train.fit.model import CONE_FINGER, FitModel, Posed, clip_thetas

#: Normalisers of the smoothness term: 5 cm for the position, 1 for the rest.
SMOOTH_SCALE = np.r_[np.full(3, 0.05), np.ones(N_DOF - 3)]
_SPHERE_T = (0.5, 1.0)
_OVERLAP_MARGIN_M = 0.001


@dataclass(frozen=True)
class Weights:
    """Weight of each term (see the module doc); 0 switches a term off."""

    data: float = 1.0
    intersection: float = 0.0
    smooth: float = 0.0
    silhouette: float = 0.0

    @classmethod
    def extras(cls) -> "Weights":
        """The default weights with every extra term on (measured in docs/fit.md)."""
        return cls(data=1.0, intersection=0.05, smooth=2.0, silhouette=0.3)


@dataclass(frozen=True, eq=False)
class Silhouette:
    """Distance (pixels, full resolution) from every pixel to the nearest hand pixel, with the
    original intrinsics; ``mirror`` when the cloud was mirrored (a right hand)."""

    dist_px: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    mirror: bool

    def outside_mm(self, pts: np.ndarray) -> np.ndarray:
        """(P, M) mm from model-space points (P, M, 3) to the silhouette (0 inside)."""
        x = -pts[..., 0] if self.mirror else pts[..., 0]
        z = np.maximum(pts[..., 2], 1e-3)
        h, w = self.dist_px.shape
        u = np.clip(np.rint(self.fx * x / z + self.cx), 0, w - 1).astype(np.intp)
        v = np.clip(np.rint(self.fy * pts[..., 1] / z + self.cy), 0, h - 1).astype(np.intp)
        return self.dist_px[v, u] * z / self.fx * 1000.0


def _finger_pairs() -> tuple[np.ndarray, np.ndarray]:
    f = np.tile(CONE_FINGER, len(_SPHERE_T))  # spheres are t-major, as in _spheres
    i, j = np.triu_indices(len(f), 1)
    keep = f[i] != f[j]
    return i[keep], j[keep]


_PAIR_I, _PAIR_J = _finger_pairs()


class Objective:
    """The penalty of one frame: model, model-space cloud (N, 3) metres, previous parameters
    (or None), silhouette (or None) and weights. Lower is better; mm units."""

    def __init__(self, model: FitModel, points: np.ndarray, weights: Weights = Weights(),
                 prev: np.ndarray | None = None, silhouette: Silhouette | None = None, k_cand: int = 3):
        self.model, self.weights = model, weights
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.prev = None if prev is None else clip_thetas(prev)[0]
        self.silhouette = silhouette
        self.k_cand = int(k_cand)
        ra, rb = model.ra, model.rb
        self._sphere_r = np.concatenate([ra + t * (rb - ra) for t in _SPHERE_T])  # (30,) cone-major per t

    # ------------------------------------------------------------------ terms

    def data_mm(self, sdf: np.ndarray) -> np.ndarray:
        return 1000.0 * np.abs(sdf).mean(axis=-1)

    def _spheres(self, posed: Posed) -> np.ndarray:
        a, b = posed.cone_a, posed.cone_b
        return np.concatenate([a + t * (b - a) for t in _SPHERE_T], axis=1)  # (P, 30, 3) canonical

    def overlaps_mm(self, posed: Posed) -> np.ndarray:
        """(P, pairs) overlap of finger spheres on different fingers, mm."""
        c = self._spheres(posed)
        d = np.linalg.norm(c[:, _PAIR_I] - c[:, _PAIR_J], axis=-1)
        r = self._sphere_r[_PAIR_I] + self._sphere_r[_PAIR_J]
        return 1000.0 * np.maximum(r - d - _OVERLAP_MARGIN_M, 0.0)

    def smooth_terms(self, thetas: np.ndarray) -> np.ndarray:
        """(P, 26) normalised parameter changes from the previous frame."""
        return (thetas - self.prev) / SMOOTH_SCALE

    def silhouette_mm(self, posed: Posed) -> np.ndarray:
        """(P, 36) mm outside the silhouette of the sphere centres and palm joints."""
        can = np.concatenate([self._spheres(posed), posed.joints[:, list(PALM_JOINTS)]], axis=1)
        cam = posed.origin[:, None, :] + can @ np.swapaxes(posed.to_camera, 1, 2)
        return self.silhouette.outside_mm(cam)

    def extras(self, posed: Posed) -> np.ndarray:
        """(P,) weighted sum of the terms other than ``data``."""
        w = self.weights
        out = np.zeros(len(posed.thetas))
        if w.intersection:
            out += w.intersection * (self.overlaps_mm(posed) ** 2).sum(axis=1)
        if w.smooth and self.prev is not None:
            out += w.smooth * (self.smooth_terms(posed.thetas) ** 2).sum(axis=1)
        if w.silhouette and self.silhouette is not None:
            out += w.silhouette * self.silhouette_mm(posed).mean(axis=1)
        return out

    # ------------------------------------------------------------------ evaluation

    def __call__(self, thetas) -> np.ndarray:
        """(P,) exact penalty (every cone at every point) of (P, 26) parameters."""
        posed = self.model.pose(np.atleast_2d(thetas))
        return self.weights.data * self.data_mm(self.model.sdf(self.points, posed)) + self.extras(posed)

    def breakdown(self, theta) -> dict[str, float]:
        """Each term of one parameter vector, unweighted (mm or mm^2), for reports."""
        posed = self.model.pose(np.atleast_2d(theta))
        out = {"data": float(self.data_mm(self.model.sdf(self.points, posed))[0]),
               "intersection": float((self.overlaps_mm(posed) ** 2).sum())}
        out["smooth"] = 0.0 if self.prev is None else float((self.smooth_terms(posed.thetas) ** 2).sum())
        out["silhouette"] = 0.0 if self.silhouette is None else float(self.silhouette_mm(posed).mean())
        return out

    def stage(self, theta, indices) -> "StageEval":
        """A fast evaluator of particles that differ from ``theta`` only in ``indices``."""
        return StageEval(self, theta, indices)


class StageEval:
    """Penalty of (P, 26) particles around one start pose (see the module doc for the cache)."""

    def __init__(self, obj: Objective, theta, indices):
        self.obj, m = obj, obj.model
        self.base = clip_thetas(theta)[0]
        idx = np.asarray(indices, dtype=np.intp)
        self.rigid_only = bool(np.all(idx < 6))
        self.articulated_only = bool(np.all(idx >= 6))
        pts = obj.points
        posed0 = m.pose(self.base[None])
        self.posed0 = posed0
        self.cand = m.nearest_cones(pts, posed0, min(obj.k_cand, N_CONES))
        n = len(pts)
        if self.rigid_only:
            # The canonical model is frozen: one cone table serves every particle.
            self.cones = m.cones_for(posed0, self.cand, n, 1)
        if self.articulated_only:
            moving = np.unique((idx - 6) // 4)
            is_moving = np.isin(CONE_FINGER, moving)
            q = m.canonical_xyz(pts, posed0)                 # the rigid part is frozen
            self.palm = m.palm(*q)[0].astype(np.float64)
            cand_fixed = np.where(is_moving[self.cand], N_CONES, self.cand)
            fixed = m.fingers(*q, m.cones_for(posed0, cand_fixed, n, 1))[0].astype(np.float64)
            self.aff = np.flatnonzero(is_moving[self.cand].any(axis=0))
            # A point without a moving cone in its list keeps its start value.
            rest = np.setdiff1d(np.arange(n), self.aff)
            self.rest_sum = float(np.abs(smin(self.palm[rest], fixed[rest], m.blend_k)).sum())
            self.fixed_aff = fixed[self.aff]
            self.palm_aff = self.palm[self.aff]
            self.q_aff = tuple(np.ascontiguousarray(c[:, self.aff]) for c in q)
            self.moving_cones = np.flatnonzero(is_moving)

    def __call__(self, thetas: np.ndarray) -> np.ndarray:
        obj, m = self.obj, self.obj.model
        t = clip_thetas(thetas)
        n = len(obj.points)
        if self.rigid_only:
            p0 = self.posed0
            posed = Posed(t, t[:, :3].copy(), m.rotation(t), p0.joints, p0.cone_a, p0.cone_b, p0.cones)
            cones = np.broadcast_to(self.cones, (12, len(t)) + self.cones.shape[2:])
            data = obj.data_mm(m.sdf(obj.points, posed, cones=np.ascontiguousarray(cones)))
        elif self.articulated_only:
            posed = m.pose(t, rotation=np.broadcast_to(self.posed0.to_camera, (len(t), 3, 3)))
            P, na = len(t), len(self.aff)
            C = np.ascontiguousarray(np.broadcast_to(posed.cones[:, :, self.moving_cones, None],
                                                     (12, P, len(self.moving_cones), na)))
            qx, qy, qz = (np.broadcast_to(c, (P, na)) for c in self.q_aff)
            fing = np.minimum(m.fingers(qx, qy, qz, C).astype(np.float64), self.fixed_aff[None])
            s = smin(self.palm_aff[None], fing, m.blend_k)
            data = 1000.0 * (np.abs(s).sum(axis=1) + self.rest_sum) / n
        else:
            posed = m.pose(t)
            data = obj.data_mm(m.sdf(obj.points, posed, self.cand))
        if len(posed.joints) != len(t):
            posed = Posed(t, posed.origin, posed.to_camera, np.broadcast_to(posed.joints, (len(t), 21, 3)),
                          np.broadcast_to(posed.cone_a, (len(t), 15, 3)),
                          np.broadcast_to(posed.cone_b, (len(t), 15, 3)), posed.cones)
        return obj.weights.data * data + obj.extras(posed)
