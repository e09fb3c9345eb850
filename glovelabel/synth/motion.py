"""Smooth, seeded random motion of two hands over a recording.

Each hand follows keyframes (one every ``key_interval_s``) joined by Catmull-Rom splines, so
position, rotation and articulation are C1-smooth. Articulation keyframes are drawn from
pose families (fist, open, point, pinch, ...) with per-joint jitter; rotation keyframes
jitter around "palm (or back) towards the camera, fingers up"; position keyframes are drawn
in image coordinates and depth inside the working volume, with occasional events: the two
hands overlap in the image at different depths, or one hand leaves the frame.

Everything is deterministic from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.synth.hand import N_DOF, theta_from

#: Pose families: degrees per finger (index, middle, ring, little, thumb) as
#: (base flexion, base abduction towards the thumb, middle flexion, distal flexion).
POSE_FAMILIES: dict[str, tuple[tuple[float, float, float, float], ...]] = {
    "open": ((0, 6, 5, 3), (0, 0, 5, 3), (0, -6, 5, 3), (0, -12, 5, 3), (0, 15, 0, 0)),
    "relaxed": ((15, 2, 20, 10), (18, 0, 22, 10), (22, -3, 25, 12), (25, -6, 25, 12), (10, 5, 10, 10)),
    "spread": ((-5, 18, 0, 0), (-5, 3, 0, 0), (-5, -12, 0, 0), (-5, -20, 0, 0), (-10, 28, -5, -5)),
    "fist": ((85, 0, 100, 60), (88, 0, 100, 60), (88, 0, 100, 60), (85, 0, 100, 60), (45, -15, 40, 45)),
    "point": ((0, 0, 5, 3), (85, 0, 100, 60), (88, 0, 100, 60), (85, 0, 100, 60), (45, -15, 40, 45)),
    "peace": ((0, 12, 5, 3), (0, -10, 5, 3), (88, 0, 100, 60), (85, 0, 100, 60), (45, -20, 40, 45)),
    "pinch": ((35, 0, 45, 30), (20, 0, 25, 15), (20, -3, 25, 15), (20, -6, 25, 15), (40, 5, 25, 30)),
    "ok": ((40, 0, 55, 35), (5, 0, 8, 5), (5, -5, 8, 5), (5, -10, 8, 5), (45, 0, 30, 35)),
    "claw": ((25, 8, 80, 70), (25, 0, 80, 70), (25, -8, 80, 70), (25, -14, 80, 70), (30, 10, 40, 50)),
    "thumbs_up": ((85, 0, 100, 60), (88, 0, 100, 60), (88, 0, 100, 60), (85, 0, 100, 60), (-10, 25, -5, -5)),
}


@dataclass(frozen=True)
class MotionConfig:
    """How the hands move. Distances in metres, angles in degrees, times in seconds."""

    fps: float = 30.0
    key_interval_s: float = 1.0
    depth_range_m: tuple[float, float] = (0.35, 0.9)
    families: tuple[str, ...] = tuple(POSE_FAMILIES)
    pose_jitter_deg: float = 8.0
    rotation_sd_deg: tuple[float, float, float] = (20.0, 30.0, 25.0)  # about camera x, y, z
    back_p: float = 0.2          # probability that a keyframe shows the back of the hand
    overlap_p: float = 0.1       # probability per keyframe that the hands overlap in the image
    leave_p: float = 0.05        # probability per keyframe and hand of leaving the frame
    tremor_m: float = 0.0015     # amplitude of a fast smooth position jitter


def catmull_rom(keys: np.ndarray, n: int, every: int) -> np.ndarray:
    """Sample a Catmull-Rom spline through ``keys`` (K, D), one key every ``every`` samples.

    Returns (n, D); sample ``k * every`` equals ``keys[k]``. Needs (K - 1) * every >= n - 1.
    """
    keys = np.asarray(keys, dtype=np.float64)
    padded = np.concatenate([keys[:1], keys, keys[-1:]], axis=0)
    t = np.arange(n) / every
    if t[-1] > len(keys) - 1:
        raise ValueError(f"catmull_rom: {len(keys)} keys cover {(len(keys) - 1) * every + 1} samples, not {n}")
    # The last key itself is reached with u = 1 on the final segment.
    i = np.minimum(np.floor(t).astype(int), len(keys) - 2)
    u = (t - i)[:, None]
    p0, p1, p2, p3 = padded[i], padded[i + 1], padded[i + 2], padded[i + 3]
    return 0.5 * ((2 * p1) + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u ** 2
                  + (-p0 + 3 * p1 - 3 * p2 + p3) * u ** 3)


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles in degrees wrapped into [-180, 180)."""
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _articulation_key(rng: np.random.Generator, cfg: MotionConfig) -> np.ndarray:
    fam = cfg.families[int(rng.integers(len(cfg.families)))]
    base = np.asarray(POSE_FAMILIES[fam], dtype=np.float64)
    return base + rng.normal(0.0, cfg.pose_jitter_deg, base.shape)


def _rotation_key(rng: np.random.Generator, cfg: MotionConfig, side: str, back: bool) -> np.ndarray:
    rot = rng.normal(0.0, cfg.rotation_sd_deg)
    # In-plane tilt: hands held up in front of the body lean inwards a little.
    rot[2] += 12.0 if side == "left" else -12.0
    if back:
        rot[1] += 180.0
    return rot


def _position_keys(rng: np.random.Generator, n_keys: int, cfg: MotionConfig, intr: Intrinsics) -> dict:
    """Wrist keyframes (n_keys, 3) in camera metres for both hands, with overlap / leave events."""
    zlo, zhi = cfg.depth_range_m
    # The person faces the camera, so their left hand appears on the image's right half.
    home = {"left": (0.52, 0.85), "right": (0.15, 0.48)}
    uvz = {s: np.empty((n_keys, 3)) for s in home}
    for k in range(n_keys):
        for s, (ulo, uhi) in home.items():
            uvz[s][k] = (rng.uniform(ulo, uhi), rng.uniform(0.55, 0.95), rng.uniform(zlo, zhi))
        if rng.random() < cfg.overlap_p:
            # Bring one hand in front of the other: same place in the image, 6-20 cm nearer.
            front, back = ("left", "right") if rng.random() < 0.5 else ("right", "left")
            uvz[front][k, 0] = uvz[back][k, 0] + rng.normal(0.0, 0.04)
            uvz[front][k, 1] = uvz[back][k, 1] + rng.normal(0.0, 0.04)
            uvz[back][k, 2] = max(uvz[back][k, 2], zlo + 0.2)
            uvz[front][k, 2] = max(zlo, uvz[back][k, 2] - rng.uniform(0.06, 0.2))
        for s in home:
            if rng.random() < cfg.leave_p:
                # Leave through the outer side or the bottom of the image.
                if rng.random() < 0.5:
                    uvz[s][k, 0] = 1.35 if s == "left" else -0.35
                else:
                    uvz[s][k, 1] = 1.6
    out = {}
    for s, a in uvz.items():
        z = a[:, 2]
        x = (a[:, 0] * intr.width - intr.cx) * z / intr.fx
        y = (a[:, 1] * intr.height - intr.cy) * z / intr.fy
        out[s] = np.stack([x, y, z], axis=1)
    return out


def two_hand_motion(rng: np.random.Generator, n_frames: int, intr: Intrinsics,
                    cfg: MotionConfig | None = None) -> dict[str, np.ndarray]:
    """``{"left": (n_frames, 26), "right": (n_frames, 26)}`` hand parameters (see hand.py).

    ``intr`` (the render's intrinsics) is used to place hands in the image.
    """
    cfg = cfg or MotionConfig()
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    every = max(1, int(round(cfg.key_interval_s * cfg.fps)))
    n_keys = n_frames // every + 2
    pos_keys = _position_keys(rng, n_keys, cfg, intr)
    out = {}
    for side in ("left", "right"):
        art = np.stack([_articulation_key(rng, cfg) for _ in range(n_keys)]).reshape(n_keys, 20)
        back = rng.random(n_keys) < cfg.back_p
        rot = np.stack([_rotation_key(rng, cfg, side, bool(b)) for b in back])
        # Unwrap so the spline turns the short way between keys that straddle +-180 deg.
        rot = np.unwrap(np.deg2rad(rot), axis=0)
        rot = np.rad2deg(rot)
        pos = catmull_rom(pos_keys[side], n_frames, every)
        # Fast tremor: a second spline with keys every ~3 frames, small amplitude.
        t_every = 3
        tremor = catmull_rom(rng.normal(0.0, cfg.tremor_m, (n_frames // t_every + 2, 3)), n_frames, t_every)
        pos = pos + tremor
        rot_f = wrap_deg(catmull_rom(rot, n_frames, every))
        art_f = catmull_rom(art, n_frames, every).reshape(n_frames, 5, 4)
        theta = np.empty((n_frames, N_DOF))
        for i in range(n_frames):
            theta[i] = theta_from(pos[i], rot_f[i], art_f[i])
        # Articulation beyond the joint limits is clipped here, not in FK, so that the
        # stored parameters are the ones actually rendered.
        theta[:, 3:] = np.clip(theta[:, 3:], 0.0, 1.0)
        out[side] = theta
    return out
