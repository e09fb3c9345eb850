"""The SDF hand model of ``glovelabel.synth.hand`` batched over many parameter vectors.

``glovelabel.synth.hand.hand_geometry`` poses one ``theta`` at a time with small Python
loops; PSO needs hundreds of poses per frame, so this module re-states the same forward
kinematics with numpy arrays of shape (P, ...) over P particles. It is the LEFT-hand model
only: a right hand's cloud is mirrored onto it (``cloud.py``). The results equal
``hand_geometry(theta, shape, "left")`` (tests/hpe_train/fit/test_model.py checks it).

Units: metres. Each posed hand is a rigid transform (``origin`` (P, 3), ``to_camera``
(P, 3, 3)) of a canonical-frame model (phalanx cones and the palm box, see hand.py), so a
camera point ``x`` has canonical coordinates ``q = (x - origin) @ to_camera``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glovelabel.synth.hand import (
    JOINT_LIMITS_DEG,
    N_CONES,
    N_DOF,
    R_CANON,
    ROTATION_RANGE_DEG,
    HandShape,
    round_cone_kernel,
    smin,
)
from glovelabel.synth.hand import TIP_INSET, base_frames, palm_xyz

_LIM = np.asarray(JOINT_LIMITS_DEG, dtype=np.float64).reshape(20, 2)
_LO = np.deg2rad(np.concatenate([[ROTATION_RANGE_DEG[0]] * 3, _LIM[:, 0]]))
_SPAN = np.deg2rad(np.concatenate([[ROTATION_RANGE_DEG[1] - ROTATION_RANGE_DEG[0]] * 3, _LIM[:, 1] - _LIM[:, 0]]))
#: Radians of theta[k] = 0 and per unit of theta[k], k = 3..25, indexed by theta's index (0..2 unused).
ANGLE_LO = np.r_[np.zeros(3), _LO]
ANGLE_SPAN = np.r_[np.zeros(3), _SPAN]

#: Cone ``3 f + s`` belongs to finger ``f``; the finger of each of the 20 articulation parameters.
CONE_FINGER = np.repeat(np.arange(5), 3)


def clip_thetas(thetas: np.ndarray) -> np.ndarray:
    """(P, 26) copy with every parameter but the position clipped to [0, 1]."""
    t = np.array(thetas, dtype=np.float64, copy=True).reshape(-1, N_DOF)
    t[:, 3:] = np.clip(t[:, 3:], 0.0, 1.0)
    return t


def _axis_rotation(a: np.ndarray, i: int, j: int, sign: float) -> np.ndarray:
    # Filling a preallocated (..., 3, 3) array: np.stack of nine planes costs several times more
    # on the small arrays PSO evaluates per iteration.
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    k = 3 - i - j
    out[..., k, k] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -sign * s
    out[..., j, i] = sign * s
    return out


def _rx(a: np.ndarray) -> np.ndarray:
    return _axis_rotation(a, 1, 2, 1.0)


def _ry(a: np.ndarray) -> np.ndarray:
    return _axis_rotation(a, 0, 2, -1.0)


def _rz(a: np.ndarray) -> np.ndarray:
    return _axis_rotation(a, 0, 1, 1.0)


@dataclass(frozen=True, eq=False)
class Posed:
    """P posed hands. ``cones`` (12, P, N_CONES + 1) canonical-frame cone constants in the
    row order of ``hand.cone_params`` (float32; the last column a far-away padding cone),
    ``joints`` (P, 21, 3) canonical metres, ``origin`` (P, 3) and ``to_camera`` (P, 3, 3)."""

    thetas: np.ndarray
    origin: np.ndarray
    to_camera: np.ndarray
    joints: np.ndarray
    cone_a: np.ndarray   # (P, 15, 3) canonical
    cone_b: np.ndarray   # (P, 15, 3) canonical
    cones: np.ndarray

    def joints_camera(self) -> np.ndarray:
        """(P, 21, 3) joints in camera space, metres."""
        return self.origin[:, None, :] + self.joints @ np.swapaxes(self.to_camera, 1, 2)

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) camera points (metres) to (P, N, 3) canonical coordinates of each hand."""
        return (np.asarray(points)[None, :, :] - self.origin[:, None, :]) @ self.to_camera


class FitModel:
    """One subject's left-hand model (``HandShape``) posed and evaluated in batches."""

    def __init__(self, shape: HandShape | None = None):
        self.shape = HandShape.default() if shape is None else shape
        s = self.shape
        self.frames = np.stack(base_frames(s))                         # (5, 3, 3)
        self.base = np.asarray(s.base_positions, dtype=np.float64)     # (5, 3)
        self.lengths = np.asarray(s.bone_lengths, dtype=np.float64)    # (5, 3)
        radii = np.asarray(s.joint_radii, dtype=np.float64)            # (5, 4)
        self.ra = radii[:, :3].reshape(-1)
        self.rb = radii[:, 1:].reshape(-1)
        self.inset = (1.0 - TIP_INSET) * radii[:, 3]
        self.blend_k = float(s.blend_k)

    def rotation(self, thetas: np.ndarray) -> np.ndarray:
        """(P, 3, 3) canonical -> camera rotations of clipped (P, 26) parameters."""
        ang = _LO[:3] + thetas[:, 3:6] * _SPAN[:3]
        return _rz(ang[:, 2]) @ _ry(ang[:, 1]) @ _rx(ang[:, 0]) @ R_CANON

    def chain(self, angles: np.ndarray, fingers) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forward kinematics of some fingers: ``angles`` (P, F, 4) radians of the fingers
        ``fingers`` (F indices). Returns canonical metres: joints (P, F, 4, 3) (base to tip),
        cone starts ``a`` and ends ``b`` (P, F, 3, 3).

        Closed form of hand.py's rotation chain (abduction about the palmar axis n, then
        flexions about the abducted lateral axis): all three flexions share that axis, so
        segment k points along ``cos(s_k) u + sin(s_k) n`` with ``u`` the abducted distal axis
        and ``s_k`` the summed flexion up to k (far fewer array operations than 3x3 products)."""
        f = np.asarray(fingers, dtype=np.intp)
        F = self.frames[f]                                                  # (F, 3, 3) columns l, d, n
        ab = angles[..., 1, None]
        u = np.sin(ab) * F[None, :, :, 0] + np.cos(ab) * F[None, :, :, 1]   # (P, F, 3)
        s = np.cumsum(angles[..., [0, 2, 3]], axis=-1)[..., None]           # (P, F, 3, 1)
        dirs = np.cos(s) * u[..., None, :] + np.sin(s) * F[None, :, None, :, 2]
        L = self.lengths[f][None, :, :, None]
        joints = np.empty(dirs.shape[:2] + (4, 3))
        joints[..., 0, :] = self.base[f][None]
        joints[..., 1:, :] = self.base[f][None, :, None] + np.cumsum(dirs * L, axis=-2)
        b = joints[..., 1:, :].copy()
        b[..., 2, :] -= dirs[..., 2, :] * self.inset[f][None, :, None]
        return joints, joints[..., :3, :], b

    def pose(self, thetas, rotation: np.ndarray | None = None) -> Posed:
        """Forward kinematics of (P, 26) parameters (clipped first), as in ``hand_geometry``.

        ``rotation`` may pass precomputed (P, 3, 3) rotations (they depend on theta[3:6] only).
        """
        t = clip_thetas(thetas)
        P = len(t)
        fing = (_LO[3:] + t[:, 6:] * _SPAN[3:]).reshape(P, 5, 4)
        jf, a, b = self.chain(fing, range(5))
        joints = np.zeros((P, 21, 3))
        joints[:, 1:] = jf.reshape(P, 20, 3)
        a, b = a.reshape(P, 15, 3), b.reshape(P, 15, 3)
        R = self.rotation(t) if rotation is None else rotation
        return Posed(t, t[:, :3].copy(), R, joints, a, b, self._cone_params(a, b))

    def cone_table(self, a: np.ndarray, b: np.ndarray, cones) -> np.ndarray:
        """(12, P, M) float32 constants of cones ``cones`` (M indices) with ends (P, M, 3)."""
        c = np.asarray(cones, dtype=np.intp)
        ba = b - a
        l2 = np.einsum("pci,pci->pc", ba, ba)
        rr = self.ra[c] - self.rb[c]
        P, M = l2.shape
        out = np.empty((12, P, M), dtype=np.float32)
        out[0:3] = np.moveaxis(a, 2, 0)
        out[3:6] = np.moveaxis(ba, 2, 0)
        out[6], out[7], out[8], out[9] = l2, rr, l2 - rr * rr, 1.0 / l2
        out[10], out[11] = self.ra[c], self.rb[c]
        return out

    def _cone_params(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        P = len(a)
        out = np.empty((12, P, N_CONES + 1), dtype=np.float32)
        out[:, :, :N_CONES] = self.cone_table(a, b, range(N_CONES))
        # The padding cone sits a kilometre away so it never wins a min (as in hand.py).
        out[:, :, N_CONES] = np.array([1e3, 1e3, 1e3, 0.01, 0.01, 0.01, 3e-4, 0, 3e-4, 1 / 3e-4, 1e-3, 1e-3])[:, None]
        return out

    def canonical_xyz(self, points: np.ndarray, posed: Posed) -> tuple[np.ndarray, ...]:
        """Canonical coordinates of (N, 3) camera points in each posed hand: three (P, N)
        contiguous float32 arrays (component-wise: batched 3x3 matmuls are slow in numpy)."""
        p = np.asarray(points, dtype=np.float64)
        T, o = posed.to_camera, posed.origin
        d = [(p[None, :, i] - o[:, i, None]).astype(np.float32) for i in range(3)]
        T32 = T.astype(np.float32)
        return tuple(d[0] * T32[:, 0, c, None] + d[1] * T32[:, 1, c, None] + d[2] * T32[:, 2, c, None]
                     for c in range(3))

    def palm(self, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray) -> np.ndarray:
        """Palm SDF (same shape as qx) metres at canonical coordinates."""
        return palm_xyz(qx, qy, qz, self.shape)

    def fingers(self, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray, cones: np.ndarray) -> np.ndarray:
        """(P, N) min over cones at canonical coordinates (P, N) float32.

        ``cones`` (12, P, K, N): per point n the K cones to take the min over (see
        :meth:`cones_for`); a min over fewer cones is never below the full min and equals it
        where the nearest cone is among them."""
        d = round_cone_kernel(qx[:, None], qy[:, None], qz[:, None], cones)
        out = d[:, 0]
        for k in range(1, d.shape[1]):
            np.minimum(out, d[:, k], out=out)
        return out

    def cones_for(self, posed: Posed, cand: np.ndarray | None, n_points: int, n_poses: int) -> np.ndarray:
        """Contiguous (12, P, K, N) cone constants: ``cand`` (K, N) indices, None = all 15."""
        if cand is None:
            C = posed.cones[:, :, :N_CONES, None]
            shape = (12, n_poses, N_CONES, n_points)
        else:
            C = posed.cones[:, :, cand]
            shape = (12, n_poses) + cand.shape
        return np.ascontiguousarray(np.broadcast_to(C, shape))

    def sdf(self, points: np.ndarray, posed: Posed, cand: np.ndarray | None = None,
            cones: np.ndarray | None = None) -> np.ndarray:
        """Hand SDF (P, N) metres (negative inside) of P posed hands at (N, 3) camera points.

        ``cand`` (K, N) restricts each point to K cones; ``cones`` passes a precomputed
        :meth:`cones_for` instead."""
        qx, qy, qz = self.canonical_xyz(points, posed)
        if cones is None:
            cones = self.cones_for(posed, cand, qx.shape[1], qx.shape[0])
        return smin(self.palm(qx, qy, qz), self.fingers(qx, qy, qz, cones), self.blend_k).astype(np.float64)

    def nearest_cones(self, points: np.ndarray, posed: Posed, k: int) -> np.ndarray:
        """(k, N) indices of the k nearest cones of the FIRST posed hand at each point."""
        qx, qy, qz = (a[:1] for a in self.canonical_xyz(points, posed))
        d = round_cone_kernel(qx[:, None], qy[:, None], qz[:, None], posed.cones[:, :1, :N_CONES, None])[0]
        return np.argsort(d, axis=0, kind="stable")[:k].astype(np.intp)
