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

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from glovelabel.synth.hand import N_CONES, N_DOF, PALM_JOINTS, smin
from hpe_train.fit.model import ANGLE_LO, ANGLE_SPAN, CONE_FINGER, FitModel, Posed, clip_thetas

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
                 prev: np.ndarray | None = None, silhouette: Silhouette | None = None, k_cand: int = 3,
                 threads: int = 1):
        self.model, self.weights = model, weights
        self.threads = int(threads)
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
        return self.silhouette_of(can, posed.origin, posed.to_camera)

    def silhouette_of(self, can: np.ndarray, origin: np.ndarray, to_camera: np.ndarray) -> np.ndarray:
        """(P, M) mm outside the silhouette of canonical points (P or 1, M, 3) of hands placed
        at ``origin`` (P, 3), ``to_camera`` (P, 3, 3)."""
        cam = origin[:, None, :] + can @ np.swapaxes(to_camera, 1, 2)
        return self.silhouette.outside_mm(cam)

    def overlap_sum(self, centres: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """(P,) sum of squared overlaps (mm^2) over the sphere ``pairs`` (indices into
        ``_PAIR_I``/``_PAIR_J``) of centres (P, 30, 3)."""
        i, j = _PAIR_I[pairs], _PAIR_J[pairs]
        d = np.linalg.norm(centres[:, i] - centres[:, j], axis=-1)
        o = np.maximum(self._sphere_r[i] + self._sphere_r[j] - d - _OVERLAP_MARGIN_M, 0.0)
        return 1e6 * (o * o).sum(axis=1)

    def smooth_sum(self, thetas: np.ndarray) -> np.ndarray:
        """(P,) weighted smoothness term (0 without a previous frame or weight)."""
        if not self.weights.smooth or self.prev is None:
            return np.zeros(len(thetas))
        return self.weights.smooth * (self.smooth_terms(thetas) ** 2).sum(axis=1)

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
        """A fast evaluator of particles that differ from ``theta`` only in ``indices``: a
        :class:`RigidStage` (position and rotation only), a :class:`FingerStage` (one finger's
        four angles) or a :class:`FullStage` (anything else)."""
        idx = np.unique(np.asarray(indices, dtype=np.intp))
        if np.all(idx < 6):
            return RigidStage(self, theta, idx)
        fingers = np.unique((idx[idx >= 6] - 6) // 4)
        if np.all(idx >= 6) and len(fingers) == 1:
            return FingerStage(self, theta, idx)
        return FullStage(self, theta, idx)

    def sphere_sets(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """(30, 3) finger sphere centres and (36, 3) silhouette points of one pose, canonical m."""
        posed = self.model.pose(np.atleast_2d(theta))
        c = self._spheres(posed)
        return c[0], np.concatenate([c, posed.joints[:, list(PALM_JOINTS)]], axis=1)[0]




_POOL: ThreadPoolExecutor | None = None


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=2, thread_name_prefix="fit")
    return _POOL


class StageEval:
    """Penalty of (P, 26) particles that differ from one start pose only in some indices.

    Each point keeps the K cones nearest to it at the start pose (see the module doc).
    With ``threads`` = 2 the particles are split in two halves evaluated on two threads
    (numpy releases the GIL inside its loops); the values do not depend on the split."""

    def __init__(self, obj: Objective, theta, indices: np.ndarray):
        self.obj, self.model = obj, obj.model
        self.base = clip_thetas(theta)[0]
        self.idx = indices
        self.posed0 = self.model.pose(self.base[None])
        self.cand = self.model.nearest_cones(obj.points, self.posed0, min(obj.k_cand, N_CONES))
        w = obj.weights
        self.w_inter = w.intersection
        self.w_sil = w.silhouette if obj.silhouette is not None else 0.0

    def __call__(self, thetas: np.ndarray) -> np.ndarray:
        t = clip_thetas(thetas)
        if self.obj.threads > 1 and len(t) >= 8:
            halves = np.array_split(t, 2)
            return np.concatenate(list(_pool().map(self._eval, halves)))
        return self._eval(t)

    def _eval(self, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _data(self, q: tuple[np.ndarray, ...], cones: np.ndarray) -> np.ndarray:
        """(P,) mm: eq. 6 at canonical points q (P, N) with per-point cones (12, P|1, K, N)."""
        m = self.model
        s = smin(m.palm(*q), m.fingers(*q, cones), m.blend_k)
        return self.obj.weights.data * 1000.0 * np.abs(s).mean(axis=1, dtype=np.float64)


class RigidStage(StageEval):
    """Position and/or rotation move: the canonical model is frozen, so one cone table, the
    intersection term and the canonical silhouette points serve every particle."""

    def __init__(self, obj: Objective, theta, indices: np.ndarray):
        super().__init__(obj, theta, indices)
        m, n = self.model, len(obj.points)
        self.cones = m.cones_for(self.posed0, self.cand, n, 1)          # (12, 1, K, N)
        self.rotates = bool(np.any(indices >= 3))
        self.const = 0.0
        if self.w_inter:
            self.const = self.w_inter * float(obj.overlap_sum(obj._spheres(self.posed0), slice(None))[0])
        self.sil_pts = obj.sphere_sets(self.base)[1][None] if self.w_sil else None

    def _eval(self, t: np.ndarray) -> np.ndarray:
        obj = self.obj
        R = self.model.rotation(t) if self.rotates else np.broadcast_to(self.posed0.to_camera, (len(t), 3, 3))
        o = t[:, :3]
        d = [(obj.points[None, :, i] - o[:, i, None]).astype(np.float32) for i in range(3)]
        R32 = R.astype(np.float32)
        q = tuple(d[0] * R32[:, 0, c, None] + d[1] * R32[:, 1, c, None] + d[2] * R32[:, 2, c, None]
                  for c in range(3))
        out = self._data(q, self.cones) + self.const + obj.smooth_sum(t)
        if self.w_sil:
            out += self.w_sil * obj.silhouette_of(self.sil_pts, o, R).mean(axis=1)
        return out


class FingerStage(StageEval):
    """One finger's four angles move: only that finger is posed per particle, only points
    whose cone list holds one of its cones are re-evaluated (with all three of its cones),
    and the extra terms are split into the part this finger changes and a constant."""

    def __init__(self, obj: Objective, theta, indices: np.ndarray):
        super().__init__(obj, theta, indices)
        m, pts, n = self.model, obj.points, len(obj.points)
        self.finger = int((indices[0] - 6) // 4)
        self.moving = np.flatnonzero(CONE_FINGER == self.finger)           # its 3 cones
        is_moving = np.isin(self.cand, self.moving)
        q = m.canonical_xyz(pts, self.posed0)                              # the rigid part is frozen
        palm = m.palm(*q)[0]
        cand_fixed = np.where(is_moving, N_CONES, self.cand)
        fixed = m.fingers(*q, m.cones_for(self.posed0, cand_fixed, n, 1))[0]
        self.aff = np.flatnonzero(is_moving.any(axis=0))
        rest = np.setdiff1d(np.arange(n), self.aff)
        # A point without a moving cone in its list keeps its start value.
        self.rest_sum = float(np.abs(smin(palm[rest], fixed[rest], m.blend_k)).sum(dtype=np.float64))
        self.n = n
        self.fixed_aff, self.palm_aff = fixed[None, self.aff], palm[None, self.aff]
        self.q_aff = tuple(np.ascontiguousarray(c[:, self.aff]) for c in q)   # (1, na)
        spheres, sil = obj.sphere_sets(self.base)
        # Sphere index t * 15 + cone (t-major, see Objective._spheres).
        self.sph_idx = np.concatenate([k * N_CONES + self.moving for k in range(len(_SPHERE_T))])
        moves = np.isin(_PAIR_I, self.sph_idx) | np.isin(_PAIR_J, self.sph_idx)
        others = np.flatnonzero(np.tile(CONE_FINGER, len(_SPHERE_T)) != self.finger)
        self.others = spheres[others]                                      # (24, 3) fixed
        r = obj._sphere_r
        self.r_pairs = r[self.sph_idx][:, None] + r[others][None] - _OVERLAP_MARGIN_M    # (6, 24)
        self.const = 0.0
        if self.w_inter:
            self.const += self.w_inter * float(obj.overlap_sum(spheres[None], np.flatnonzero(~moves))[0])
        if self.w_sil:
            keep = np.setdiff1d(np.arange(len(sil)), self.sph_idx)
            self.sil_fixed = float(obj.silhouette_of(sil[None, keep], self.posed0.origin,
                                                     self.posed0.to_camera).sum())
            self.n_sil = len(sil)

    def _eval(self, t: np.ndarray) -> np.ndarray:
        obj, m, P = self.obj, self.model, len(t)
        f = self.finger
        sl = slice(6 + 4 * f, 10 + 4 * f)
        ang = ANGLE_LO[sl] + t[:, sl] * ANGLE_SPAN[sl]
        _, a, b = m.chain(ang[:, None, :], [f])
        a, b = a[:, 0], b[:, 0]                                            # (P, 3, 3)
        C = m.cone_table(a, b, self.moving)[:, :, :, None]                 # (12, P, 3, 1)
        fing = np.minimum(m.fingers(*self.q_aff, C), self.fixed_aff)
        s = smin(self.palm_aff, fing, m.blend_k)
        data = 1000.0 * (np.abs(s).sum(axis=1, dtype=np.float64) + self.rest_sum) / self.n
        out = obj.weights.data * data + self.const + obj.smooth_sum(t)
        if self.w_inter or self.w_sil:
            moved = np.concatenate([a + k * (b - a) for k in _SPHERE_T], axis=1)   # (P, 6, 3)
        if self.w_inter:
            d = np.sqrt(((moved[:, :, None, :] - self.others[None, None]) ** 2).sum(axis=-1))
            o = np.maximum(self.r_pairs - d, 0.0)
            out += self.w_inter * 1e6 * (o * o).sum(axis=(1, 2))
        if self.w_sil:
            p0 = self.posed0
            mov = obj.silhouette_of(moved, np.repeat(p0.origin, P, axis=0), np.repeat(p0.to_camera, P, axis=0))
            out += self.w_sil * (mov.sum(axis=1) + self.sil_fixed) / self.n_sil
        return out


class FullStage(StageEval):
    """Anything moves: every particle is posed in full, each point against its K cones. Rows
    6-11 of the cone constants (length, radii) do not depend on the pose: only the six
    position rows are gathered per particle."""

    def __init__(self, obj: Objective, theta, indices: np.ndarray):
        super().__init__(obj, theta, indices)
        self.fixed_rows = self.posed0.cones[6:, :, self.cand]              # (6, 1, K, N)

    def _eval(self, t: np.ndarray) -> np.ndarray:
        m, obj = self.model, self.obj
        posed = m.pose(t)
        q = m.canonical_xyz(obj.points, posed)
        moving = posed.cones[:6, :, self.cand]                              # (6, P, K, N)
        cones = tuple(moving) + tuple(self.fixed_rows)
        return self._data(q, cones) + obj.extras(posed)
