"""Articulated SDF hand model (thesis §4.2-4.3, DESIGN §8): 26 DoF, left hand natively.

Frames
------
Camera space: metres, x right, y down, z forward (DESIGN §2).

The hand's *canonical* frame (metres, origin at the wrist joint 0) is that of a LEFT hand:
x radial (towards the thumb), y distal (towards the finger tips), z palmar (out of the
palm). At the rest rotation (all three rotation parameters 0.5) the canonical frame maps to
camera space by ``R_CANON = diag(1, -1, -1)``: the palm faces the camera, the fingers point
up the image and the thumb points to the image's right, as when you look at your own open
left palm. A RIGHT hand is the left model mirrored in the canonical frame (x -> -x), so
the same code serves both and a right hand at rest has its thumb to the image's left.

Parameters ``theta`` (26,)
--------------------------
- ``theta[0:3]``: wrist (joint 0) position in camera space, metres (not normalised).
- ``theta[3:6]``: rotation, each in [0, 1] mapped linearly to [-180, 180] deg; the hand's
  orientation is ``Rz(c) @ Ry(b) @ Rx(a) @ R_CANON`` with angles about the camera axes
  (0.5, 0.5, 0.5 = rest: palm to the camera, fingers up).
- ``theta[6 + 4 f + j]`` for finger ``f`` in MSRA order (0 index, 1 middle, 2 ring,
  3 little, 4 thumb) and ``j``: 0 base flexion, 1 base abduction (positive = towards the
  thumb side), 2 middle joint flexion, 3 distal joint flexion. Each in [0, 1] maps linearly
  into the joint limits of :data:`JOINT_LIMITS_DEG` (values outside [0, 1] are clipped).
  For the thumb the "base" is the carpometacarpal joint (MSRA's thumb "mcp", joint 17),
  the middle joint its MCP (MSRA "pip", 18) and the distal joint its IP (MSRA "dip", 19).

Joint limits (degrees; flexion positive = towards the palm)::

    finger   base flex   base abd    middle flex  distal flex
    index    -30 .. 90   -20 .. 20   -5 .. 110    -5 .. 90
    middle   -30 .. 90   -20 .. 20   -5 .. 110    -5 .. 90
    ring     -30 .. 90   -20 .. 20   -5 .. 110    -5 .. 90
    little   -30 .. 90   -20 .. 20   -5 .. 110    -5 .. 90
    thumb    -20 .. 60   -30 .. 30   -10 .. 60    -20 .. 80

SDF
---
Each phalanx is Inigo Quilez's exact rounded cone between consecutive joints (the distal
one ends just short of the tip joint, so that the tip joint lies 0.2 tip radii inside the
finger end); the palm is a rounded box whose width narrows along a quarter sine from the
knuckles to the wrist. The fifteen phalanges are joined with an exact ``min`` (so neighbouring fingers
do not web together) and that union with the palm by the polynomial smooth minimum
``smin(a, b, k) = min(a, b) - h^2 k / 4, h = max(k - |a - b|, 0) / k`` with
``k = HandShape.blend_k`` (10 mm by default: it fills the knuckle and thenar creases and
adds at most k/4 = 2.5 mm of material).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields, replace

import numpy as np

from glovelabel.joints import FINGER_JOINTS, JOINT_NAMES, N_JOINTS, PALM_JOINTS  # noqa: F401  (re-exported)

N_DOF = 26
#: Rounded cones (phalanges) in the SDF: 5 fingers x 3; index N_CONES is the padding cone.
N_CONES = 15
DUMMY_CONE = N_CONES

FINGER_NAMES: tuple[str, ...] = ("index", "middle", "ring", "little", "thumb")

#: Parent of each joint in the kinematic tree (-1 for the wrist).
PARENTS: tuple[int, ...] = (-1,) + tuple(0 if j % 4 == 1 else j - 1 for j in range(1, N_JOINTS))

#: (lo, hi) degrees for (base flex, base abd, middle flex, distal flex) per finger.
JOINT_LIMITS_DEG: tuple[tuple[tuple[float, float], ...], ...] = (
    ((-30.0, 90.0), (-20.0, 20.0), (-5.0, 110.0), (-5.0, 90.0)),
    ((-30.0, 90.0), (-20.0, 20.0), (-5.0, 110.0), (-5.0, 90.0)),
    ((-30.0, 90.0), (-20.0, 20.0), (-5.0, 110.0), (-5.0, 90.0)),
    ((-30.0, 90.0), (-20.0, 20.0), (-5.0, 110.0), (-5.0, 90.0)),
    ((-20.0, 60.0), (-30.0, 30.0), (-10.0, 60.0), (-20.0, 80.0)),
)
ROTATION_RANGE_DEG = (-180.0, 180.0)

#: Canonical (left hand) frame -> camera frame at the rest rotation.
R_CANON = np.diag([1.0, -1.0, -1.0])
_MIRROR = np.diag([-1.0, 1.0, 1.0])

#: Fraction of the tip radius by which the tip joint lies inside the finger end.
TIP_INSET = 0.2

#: Relaxed open hand, degrees per finger (base flex, base abd, middle flex, distal flex).
_REST_FINGERS_DEG = (
    (8.0, 0.0, 10.0, 5.0),
    (8.0, 0.0, 10.0, 5.0),
    (8.0, 0.0, 10.0, 5.0),
    (8.0, 0.0, 10.0, 5.0),
    (10.0, 0.0, 10.0, 10.0),
)


@dataclass(frozen=True)
class HandShape:
    """Geometry of one subject's hand; all lengths in metres, canonical LEFT-hand frame.

    Finger tuples are in MSRA finger order (index, middle, ring, little, thumb).
    """

    #: Segment lengths (proximal, middle, distal); for the thumb (metacarpal, proximal, distal).
    bone_lengths: tuple[tuple[float, float, float], ...] = (
        (0.040, 0.024, 0.021),
        (0.044, 0.028, 0.022),
        (0.041, 0.027, 0.021),
        (0.032, 0.020, 0.019),
        (0.040, 0.032, 0.027),
    )
    #: Surface radius at (base, middle, distal, tip) joints.
    joint_radii: tuple[tuple[float, float, float, float], ...] = (
        (0.0095, 0.0085, 0.0076, 0.0068),
        (0.0098, 0.0088, 0.0078, 0.0070),
        (0.0092, 0.0083, 0.0074, 0.0066),
        (0.0082, 0.0074, 0.0066, 0.0060),
        (0.0140, 0.0110, 0.0098, 0.0085),
    )
    #: Base joint (finger MCP, thumb CMC) positions (x radial, y distal, z palmar).
    base_positions: tuple[tuple[float, float, float], ...] = (
        (0.027, 0.088, 0.0),
        (0.008, 0.092, 0.0),
        (-0.011, 0.088, 0.0),
        (-0.028, 0.080, 0.0),
        (0.020, 0.022, 0.006),
    )
    #: Rest splay of each finger about the palm normal, degrees (positive = radial).
    splay_deg: tuple[float, ...] = (5.0, 0.0, -5.0, -11.0, 0.0)
    #: Thumb rest direction: angle from the distal axis towards radial, degrees.
    thumb_angle_deg: float = 42.0
    #: Thumb rest lift out of the palm plane towards palmar, degrees.
    thumb_lift_deg: float = 12.0
    #: Palm width at the knuckles and at the wrist (x extent), metres.
    palm_width: float = 0.080
    palm_wrist_width: float = 0.056
    #: Palm y extent from ``palm_y0`` (just proximal of the wrist) to the knuckle line.
    palm_y0: float = -0.006
    palm_length: float = 0.093
    palm_thickness: float = 0.025
    palm_rounding: float = 0.009
    #: Smooth-min blend radius between phalanges and palm, metres.
    blend_k: float = 0.010

    @classmethod
    def default(cls) -> "HandShape":
        """The generic adult hand (middle finger tip ~18.5 cm from the wrist)."""
        return cls()

    def scaled(self, s: float) -> "HandShape":
        """Every length multiplied by ``s`` (angles unchanged)."""
        if not (np.isfinite(s) and s > 0):
            raise ValueError(f"HandShape.scaled: scale must be positive, got {s}")
        changes = {}
        for f in fields(self):
            if f.name in ("splay_deg", "thumb_angle_deg", "thumb_lift_deg"):
                continue
            changes[f.name] = _scale_nested(getattr(self, f.name), s)
        return replace(self, **changes)

    @classmethod
    def sample(cls, rng: np.random.Generator, variation: float = 0.08) -> "HandShape":
        """A plausible adult hand: overall scale ~ N(1, variation) clipped to +-2 sigma,
        per-finger length, thickness and palm factors ~ N(1, variation / 2)."""
        if variation < 0:
            raise ValueError(f"HandShape.sample: variation must be >= 0, got {variation}")
        base = cls.default()
        if variation == 0:
            return base

        def fac(n=None, sd=variation / 2):
            return np.clip(rng.normal(1.0, sd, n), 1 - 2 * sd, 1 + 2 * sd)

        length_f = fac(5)
        thick = float(fac())
        palm_w, palm_l = float(fac()), float(fac())
        bones = tuple(tuple(float(v * length_f[i]) for v in b) for i, b in enumerate(base.bone_lengths))
        radii = tuple(tuple(float(v * thick) for v in r) for r in base.joint_radii)
        bases = tuple((float(p[0] * palm_w), float(p[1] * palm_l), float(p[2])) for p in base.base_positions)
        splay = tuple(float(v + rng.normal(0.0, 2.0)) for v in base.splay_deg[:4]) + (0.0,)
        shape = replace(
            base, bone_lengths=bones, joint_radii=radii, base_positions=bases, splay_deg=splay,
            thumb_angle_deg=float(base.thumb_angle_deg + rng.normal(0.0, 3.0)),
            palm_width=base.palm_width * palm_w, palm_wrist_width=base.palm_wrist_width * palm_w,
            palm_length=base.palm_length * palm_l, palm_y0=base.palm_y0 * palm_l,
            palm_thickness=base.palm_thickness * thick,
        )
        return shape.scaled(float(fac(sd=variation)))


def _scale_nested(v, s):
    if isinstance(v, tuple):
        return tuple(_scale_nested(x, s) for x in v)
    return float(v) * s


# ----------------------------------------------------------------------------- parameters

def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _check_theta(theta) -> np.ndarray:
    t = np.asarray(theta, dtype=np.float64)
    if t.shape != (N_DOF,):
        raise ValueError(f"theta must have shape ({N_DOF},), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("theta contains NaN or infinite values")
    return t


def _check_side(side: str) -> str:
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    return side


def clip_theta(theta) -> np.ndarray:
    """Copy of ``theta`` with every parameter except the position clipped to [0, 1]."""
    t = _check_theta(theta).copy()
    t[3:] = np.clip(t[3:], 0.0, 1.0)
    return t


def _to_unit(deg: float, lo: float, hi: float) -> float:
    return (deg - lo) / (hi - lo)


def theta_from(position=(0.0, 0.0, 0.5), rotation_deg=(0.0, 0.0, 0.0), fingers_deg=None) -> np.ndarray:
    """Build ``theta`` from physical values.

    ``position``: wrist in camera space, metres. ``rotation_deg``: (about x, about y, about z)
    in degrees, applied as ``Rz @ Ry @ Rx`` on top of the rest orientation. ``fingers_deg``:
    5 x 4 degrees (base flex, base abd, middle flex, distal flex) in MSRA finger order;
    ``None`` = the relaxed open hand. Values beyond the joint limits end up outside [0, 1]
    (forward kinematics clips them).
    """
    t = np.empty(N_DOF)
    t[0:3] = np.asarray(position, dtype=np.float64)
    lo, hi = ROTATION_RANGE_DEG
    t[3:6] = [_to_unit(float(a), lo, hi) for a in rotation_deg]
    fd = np.asarray(_REST_FINGERS_DEG if fingers_deg is None else fingers_deg, dtype=np.float64)
    if fd.shape != (5, 4):
        raise ValueError(f"fingers_deg must be 5 x 4 degrees, got shape {fd.shape}")
    for f in range(5):
        for j in range(4):
            t[6 + 4 * f + j] = _to_unit(fd[f, j], *JOINT_LIMITS_DEG[f][j])
    return t


def rest_pose(position=(0.0, 0.0, 0.5)) -> np.ndarray:
    """``theta`` of the relaxed open left/right hand, palm to the camera, wrist at ``position`` (m)."""
    return theta_from(position)


_LIMITS = np.asarray(JOINT_LIMITS_DEG, dtype=np.float64).reshape(20, 2)
_LO_DEG = np.concatenate([[ROTATION_RANGE_DEG[0]] * 3, _LIMITS[:, 0]])
_SPAN_DEG = np.concatenate([[ROTATION_RANGE_DEG[1] - ROTATION_RANGE_DEG[0]] * 3, _LIMITS[:, 1] - _LIMITS[:, 0]])


def _degrees_of(t: np.ndarray) -> np.ndarray:
    """(23,) degrees (rotation 3, fingers 20) of an already clipped theta."""
    return _LO_DEG + t[3:] * _SPAN_DEG


def theta_to_degrees(theta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position metres (3,), rotation degrees (3,), finger angles degrees (5, 4)) after clipping."""
    t = clip_theta(theta)
    deg = _degrees_of(t)
    return t[0:3].copy(), deg[:3], deg[3:].reshape(5, 4)


def _rotation_from_deg(rot_deg: np.ndarray) -> np.ndarray:
    a, b, c = np.deg2rad(rot_deg)
    return _rot_z(c) @ _rot_y(b) @ _rot_x(a) @ R_CANON


def global_rotation(theta) -> np.ndarray:
    """3x3 rotation taking the canonical hand frame to camera space (no mirroring)."""
    return _rotation_from_deg(_degrees_of(clip_theta(theta))[:3])


# ----------------------------------------------------------------------------- kinematics

@functools.lru_cache(maxsize=64)
def base_frames(shape: HandShape) -> tuple[np.ndarray, ...]:
    """Rest frames (columns lateral l, distal d, palmar n; l x d = n) of the five base joints."""
    frames = []
    for f in range(4):
        frames.append(_rot_z(-np.deg2rad(shape.splay_deg[f])))  # positive splay tilts +y towards +x
    # Thumb: distal axis tilted radially by thumb_angle and lifted palmar by thumb_lift. Its
    # flexion direction is mostly ulnar (15 deg palmar), so flexing sweeps the thumb across
    # the palm and abduction lifts it out of the palm plane; with the flexion direction at
    # 45 deg the tip could not come nearer than ~57 mm to the little finger's base (now 33 mm).
    ta, tl = np.deg2rad(shape.thumb_angle_deg), np.deg2rad(shape.thumb_lift_deg)
    d = np.array([np.sin(ta) * np.cos(tl), np.cos(ta) * np.cos(tl), np.sin(tl)])
    towards = np.array([-np.cos(np.deg2rad(15.0)), 0.0, np.sin(np.deg2rad(15.0))])
    n = towards - d * (towards @ d)
    n /= np.linalg.norm(n)
    lat = np.cross(d, n)
    frames.append(np.stack([lat, d, n], axis=1))
    for fr in frames:
        fr.flags.writeable = False  # cached and shared between calls
    return tuple(frames)


@dataclass(frozen=True, eq=False)
class HandGeometry:
    """Posed hand: everything the SDF and the renderer need, camera space, metres.

    ``bone_rotations[b]`` (15, 3, 3) are the canonical-frame (left hand) frames of the bones
    (columns lateral, distal, palmar), bone ``b = 3 f + s`` for finger ``f`` segment ``s``;
    ``to_camera`` (3x3) maps canonical vectors to camera space (it includes the mirror for a
    right hand, so its determinant is -1 then); camera point = ``origin + to_camera @ p``.
    """

    side: str
    joints: np.ndarray          # (21, 3) camera space
    joints_canonical: np.ndarray  # (21, 3) canonical left-hand frame
    bone_rotations: np.ndarray  # (15, 3, 3) canonical frame
    cone_a: np.ndarray          # (15, 3) camera space, start centre of each rounded cone
    cone_b: np.ndarray          # (15, 3) camera space, end centre
    cone_ra: np.ndarray         # (15,) radius at a
    cone_rb: np.ndarray         # (15,) radius at b
    origin: np.ndarray          # (3,) wrist, camera space
    to_camera: np.ndarray       # (3, 3)
    shape: HandShape
    cone_params: np.ndarray     # (12, N_CONES + 1) see cone_params(); last column = DUMMY_CONE
    cone_params32: np.ndarray   # the same in float32

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) camera-space points to the canonical left-hand frame (an isometry)."""
        # to_camera is orthogonal (rotation, possibly times a mirror), so its inverse is its transpose.
        return (np.asarray(points, dtype=np.float64) - self.origin) @ self.to_camera

    def bounding_spheres(self) -> tuple[np.ndarray, np.ndarray]:
        """(centres (M, 3), radii (M,)) of spheres that together contain the whole hand surface."""
        s = self.shape
        palm_c_can, palm_h = _palm_box(s)
        palm_c = self.origin + self.to_camera @ palm_c_can
        palm_r = float(np.linalg.norm(palm_h + s.palm_rounding))
        mid = 0.5 * (self.cone_a + self.cone_b)
        rad = 0.5 * np.linalg.norm(self.cone_b - self.cone_a, axis=1) + np.maximum(self.cone_ra, self.cone_rb)
        centres = np.vstack([palm_c[None], mid])
        radii = np.concatenate([[palm_r], rad]) + 0.25 * s.blend_k
        return centres, radii


def hand_geometry(theta, shape: HandShape | None = None, side: str = "left") -> HandGeometry:
    """Pose the hand: joints, bone frames and SDF pieces for ``theta`` (see module doc)."""
    t = clip_theta(theta)
    shape = HandShape.default() if shape is None else shape
    _check_side(side)
    deg = _degrees_of(t)
    fing = np.deg2rad(deg[3:]).reshape(5, 4)

    joints = np.zeros((N_JOINTS, 3))
    rots = np.zeros((15, 3, 3))
    ends = np.zeros((15, 3))
    frames = base_frames(shape)
    for f in range(5):
        flex0, abd, flex1, flex2 = fing[f]
        # Abduction about the palmar axis (negative angle moves distal towards +lateral),
        # then flexion about the (abducted) lateral axis, which tilts distal towards palmar.
        R = frames[f] @ _rot_z(-abd) @ _rot_x(flex0)
        p = np.asarray(shape.base_positions[f], dtype=np.float64)
        j0 = 1 + 4 * f
        joints[j0] = p
        for s_, (L, flex_next) in enumerate(zip(shape.bone_lengths[f], (flex1, flex2, None), strict=True)):
            rots[3 * f + s_] = R
            p = p + R[:, 1] * L
            joints[j0 + s_ + 1] = p
            ends[3 * f + s_] = p
            if flex_next is not None:
                R = R @ _rot_x(flex_next)
    # The last cone of each finger stops short of the tip so the tip joint is just inside.
    radii = np.asarray(shape.joint_radii, dtype=np.float64)
    starts = np.array([joints[1 + 4 * f + s_] for f in range(5) for s_ in range(3)])
    ra = radii[:, :3].reshape(-1)
    rb = radii[:, 1:].reshape(-1)
    for f in range(5):
        b = 3 * f + 2
        ends[b] = ends[b] - rots[b][:, 1] * (1.0 - TIP_INSET) * rb[b]

    to_cam = _rotation_from_deg(deg[:3]) @ (_MIRROR if side == "right" else np.eye(3))
    origin = t[0:3].copy()
    cone_a = origin + starts @ to_cam.T
    cone_b = origin + ends @ to_cam.T
    # The padding cone sits a kilometre away so it never wins a min.
    far = np.array([[1e3, 1e3, 1e3]])
    params = cone_params(np.vstack([cone_a, far]), np.vstack([cone_b, far + 0.01]),
                         np.append(ra, 0.001), np.append(rb, 0.001))
    return HandGeometry(
        side=side,
        joints=origin + joints @ to_cam.T,
        joints_canonical=joints,
        bone_rotations=rots,
        cone_a=cone_a,
        cone_b=cone_b,
        cone_ra=ra,
        cone_rb=rb,
        origin=origin,
        to_camera=to_cam,
        shape=shape,
        cone_params=params,
        cone_params32=params.astype(np.float32),
    )


def forward_kinematics(theta, shape: HandShape | None = None, side: str = "left") -> np.ndarray:
    """(21, 3) float64 joint positions in camera space, metres, MSRA order (see JOINT_NAMES)."""
    return hand_geometry(theta, shape, side).joints


# ----------------------------------------------------------------------------- SDF primitives

def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (IQ): ``min(a, b) - h^2 k / 4``, h = max(k - |a-b|, 0) / k.

    ``a``, ``b`` distances and ``k`` the blend radius, all in the same unit (metres here).
    """
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * (0.25 * k)


def cone_params(a, b, ra, rb) -> np.ndarray:
    """(12, M) shape constants of M rounded cones for :func:`round_cone_kernel`.

    Rows: ax ay az, bax bay baz (b - a), l2 = |b - a|^2, rr = ra - rb, a2 = l2 - rr^2,
    il2 = 1 / l2, ra, rb; metres (squared where the name says so).
    """
    a = np.atleast_2d(np.asarray(a, dtype=np.float64))
    b = np.atleast_2d(np.asarray(b, dtype=np.float64))
    ra = np.atleast_1d(np.asarray(ra, dtype=np.float64))
    rb = np.atleast_1d(np.asarray(rb, dtype=np.float64))
    ba = b - a
    l2 = np.einsum("ij,ij->i", ba, ba)
    rr = ra - rb
    return np.vstack([a.T, ba.T, l2, rr, l2 - rr * rr, 1.0 / l2, ra, rb])


def round_cone_kernel(px, py, pz, P) -> np.ndarray:
    """Exact rounded-cone SDF (Inigo Quilez's sdRoundCone), metres.

    ``px, py, pz`` point coordinates and ``P`` the 12 rows of :func:`cone_params`, all
    broadcastable to one shape (e.g. points (1, N) and cones (M, 1), or both (K, N)).
    """
    ax, ay, az, bax, bay, baz, l2, rr, a2, il2, ra, _rb = P
    pax = px - ax
    pay = py - ay
    paz = pz - az
    y = pax * bax + pay * bay + paz * baz
    z = y - l2
    # |pa * l2 - ba * y|^2 expanded: l2 * (l2 |pa|^2 - y^2); clamp rounding noise at 0.
    x2 = np.maximum(l2 * (l2 * (pax * pax + pay * pay + paz * paz) - y * y), 0.0)
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    d_b = np.sqrt(x2 + z2) * il2 - _rb
    d_a = np.sqrt(x2 + y2) * il2 - ra
    d_s = (np.sqrt(x2 * a2 * il2) + y * rr) * il2 - ra
    return np.where(np.sign(z) * a2 * z2 > k, d_b, np.where(np.sign(y) * a2 * y2 < k, d_a, d_s))


def sd_round_cone(p: np.ndarray, a: np.ndarray, b: np.ndarray, ra: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """Exact rounded-cone SDF (Inigo Quilez), batched: (M, N) distances, metres.

    ``p`` (N, 3) points; ``a``, ``b`` (M, 3) end centres; ``ra``, ``rb`` (M,) end radii.
    Requires ``|ra - rb| < |b - a|`` for every cone.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    P = cone_params(a, b, ra, rb)[:, :, None]
    return round_cone_kernel(p[None, :, 0], p[None, :, 1], p[None, :, 2], P)


def sd_round_box(q: np.ndarray, half: np.ndarray, r: float) -> np.ndarray:
    """Rounded-box SDF in the box frame: ``q`` (N, 3) metres, ``half`` outer half extents (3,) or (N, 3)."""
    q = np.asarray(q, dtype=np.float64)
    h = np.broadcast_to(np.asarray(half, dtype=np.float64) - r, q.shape)
    return _round_box_xyz(q[:, 0], q[:, 1], q[:, 2], h[:, 0], h[:, 1], h[:, 2], r)


def _round_box_xyz(x, y, z, hx, hy, hz, r):
    # Component-wise: reductions over a length-3 last axis are slow in numpy.
    dx = np.abs(x) - hx
    dy = np.abs(y) - hy
    dz = np.abs(z) - hz
    ox, oy, oz = np.maximum(dx, 0.0), np.maximum(dy, 0.0), np.maximum(dz, 0.0)
    inside = np.minimum(np.maximum(dx, np.maximum(dy, dz)), 0.0)
    return np.sqrt(ox * ox + oy * oy + oz * oz) + inside - r


def _palm_box(shape: HandShape) -> tuple[np.ndarray, np.ndarray]:
    """(centre, outer half extents at the knuckles) of the palm box, canonical frame, metres."""
    c = np.array([0.0, shape.palm_y0 + 0.5 * shape.palm_length, 0.0])
    h = np.array([0.5 * shape.palm_width, 0.5 * shape.palm_length, 0.5 * shape.palm_thickness])
    return c, h


def palm_sdf_canonical(q: np.ndarray, shape: HandShape) -> np.ndarray:
    """Palm SDF (metres) at (N, 3) canonical-frame points: a rounded box tapering to the wrist.

    The half width is ``palm_width / 2`` over the distal 45 % and narrows along a quarter
    sine (the thesis deforms its palm box with trigonometric functions too) to
    ``palm_wrist_width / 2`` at the wrist edge. The steepest slope is ~0.3, so the field's
    gradient stays below ~1.05: close enough to a distance for sphere tracing.
    """
    q = np.asarray(q, dtype=np.float64)
    return palm_xyz(q[:, 0], q[:, 1], q[:, 2], shape)


#: Fraction of the palm length (from the wrist edge) over which the palm narrows.
_PALM_TAPER_FRACTION = 0.55


def palm_xyz(x, y, z, shape: HandShape):
    """The palm SDF (metres) at canonical-frame coordinates ``x, y, z`` (arrays, metres)."""
    c, h = _palm_box(shape)
    y = y - c[1]
    # Full width over the distal 45 %, then a quarter-sine narrowing to the wrist edge.
    tpar = np.clip((y + h[1]) / (2 * h[1] * _PALM_TAPER_FRACTION), 0.0, 1.0)
    r = shape.palm_rounding
    hx = 0.5 * shape.palm_wrist_width + np.sin(0.5 * np.pi * tpar) * (
        0.5 * (shape.palm_width - shape.palm_wrist_width)) - r
    return _round_box_xyz(x - c[0], y, z - c[2], hx, h[1] - r, h[2] - r, r)


def palm_sdf(points: np.ndarray, geom: HandGeometry) -> np.ndarray:
    """Palm SDF (N,) metres at (N, 3) camera-space points of a posed hand."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    T, o = geom.to_camera, geom.origin
    px, py, pz = p[:, 0] - o[0], p[:, 1] - o[1], p[:, 2] - o[2]
    # Canonical coordinates q = T^T (p - o), component-wise.
    qx = px * T[0, 0] + py * T[1, 0] + pz * T[2, 0]
    qy = px * T[0, 1] + py * T[1, 1] + pz * T[2, 1]
    qz = px * T[0, 2] + py * T[1, 2] + pz * T[2, 2]
    return palm_xyz(qx, qy, qz, geom.shape)


_CHUNK = 32768


def hand_sdf_geometry(points: np.ndarray, geom: HandGeometry) -> np.ndarray:
    """Hand SDF (metres, negative inside) at (N, 3) camera-space points for a posed hand."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(pts))
    P = geom.cone_params[:, :N_CONES, None]
    for s in range(0, len(pts), _CHUNK):
        p = pts[s:s + _CHUNK]
        fingers = round_cone_kernel(p[None, :, 0], p[None, :, 1], p[None, :, 2], P).min(axis=0)
        palm = palm_sdf(p, geom)
        out[s:s + _CHUNK] = smin(palm, fingers, geom.shape.blend_k)
    return out


def hand_sdf_candidates(points: np.ndarray, geom: HandGeometry, cand: np.ndarray,
                        fast: bool = False) -> np.ndarray:
    """Hand SDF (N,) metres using, per point, only the cones ``cand[:, i]`` (K, N) ints.

    ``DUMMY_CONE`` pads a short list. The result is never below the full SDF, and equals it
    at every point where the full SDF is below ``0.75 * blend_k`` provided each omitted cone
    is farther than ``2 * blend_k`` (an omitted cone then never is the finger minimum within
    ``blend_k`` of the palm value, so neither the min nor the smooth min changes). With
    ``fast`` the phalanges are evaluated in float32 (~1e-7 m rounding at 1 m from the camera,
    twice as fast); the palm and the result stay float64.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if fast:
        P = geom.cone_params32[:, cand]
        q = p.astype(np.float32)
    else:
        P = geom.cone_params[:, cand]
        q = p
    fingers = round_cone_kernel(q[None, :, 0], q[None, :, 1], q[None, :, 2], P).min(axis=0)
    palm = palm_sdf(p, geom)
    return smin(palm, fingers.astype(np.float64), geom.shape.blend_k)


def nearest_cones(points: np.ndarray, geom: HandGeometry, cand: np.ndarray, n: int = 2) -> np.ndarray:
    """(n, N) indices of the ``n`` nearest cones among ``cand`` (K, N) at each point."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if cand.shape[0] <= n:
        return cand
    q = p.astype(np.float32)
    d = round_cone_kernel(q[None, :, 0], q[None, :, 1], q[None, :, 2], geom.cone_params32[:, cand])
    best = np.argsort(d, axis=0, kind="stable")[:n]
    return np.take_along_axis(cand, best, axis=0)


def hand_sdf(points: np.ndarray, theta, shape: HandShape | None = None, side: str = "left") -> np.ndarray:
    """Signed distance (N,) metres from (N, 3) camera-space points (metres) to the hand surface.

    Negative inside. Vectorised and chunked: 1e6 points take about a second on one core.
    """
    return hand_sdf_geometry(points, hand_geometry(theta, shape, side))


def sdf_penalty(points: np.ndarray, theta, shape: HandShape | None = None, side: str = "left") -> float:
    """Thesis eq. 6: mean |sdHand(theta, L_i)| in metres over a hand point cloud ``points`` (N, 3).

    The PSO objective of §4.4; 0 when every point lies on the model's surface.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise ValueError("sdf_penalty: the point cloud is empty")
    return float(np.mean(np.abs(hand_sdf(p, theta, shape, side))))


def sdf_normals_fn(sdf, points: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """Unit outward normals (N, 3) of the field ``sdf`` by central differences (thesis eq. 5).

    ``eps`` is the difference step in metres (0.1 mm default).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    offs = np.concatenate([np.eye(3) * eps, -np.eye(3) * eps])
    probe = (p[None, :, :] + offs[:, None, :]).reshape(-1, 3)
    v = sdf(probe).reshape(6, n)
    g = (v[:3] - v[3:]).T / (2 * eps)
    norm = np.linalg.norm(g, axis=1, keepdims=True)
    return g / np.where(norm > 0, norm, 1.0)


def sdf_normals(points: np.ndarray, theta, shape: HandShape | None = None, side: str = "left",
                eps: float = 1e-4) -> np.ndarray:
    """Unit outward hand-surface normals (N, 3) at camera-space points (metres), eq. 5."""
    geom = hand_geometry(theta, shape, side)
    return sdf_normals_fn(lambda q: hand_sdf_geometry(q, geom), points, eps)
