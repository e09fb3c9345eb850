"""Scene primitives for the synthetic renderer, with their ray intersections.

All geometry is in camera space, metres (x right, y down, z forward). Colours are RGB in
0..255. ``label`` is what the primitive writes into the label image (0 for everything that
is not a hand, DESIGN §2).

Rays are those of the pinhole camera through pixel centres at integer (column, row):
direction ``d = ((u - cx) / fx, (v - cy) / fy, 1)``, *not* normalised, so that the ray
parameter ``t`` of ``p = t d`` is the z-depth directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glovelabel.synth.hand import sd_round_box, sd_round_cone, sdf_normals_fn

_MISS = np.inf


def _vec(v, n: int, name: str) -> tuple[float, ...]:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {v!r}")
    return tuple(float(x) for x in a)


def _rot(v, name: str) -> tuple[tuple[float, ...], ...]:
    R = np.asarray(v, dtype=np.float64)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} must be a 3x3 rotation matrix, got {v!r}")
    return tuple(tuple(float(x) for x in row) for row in R)


def euler_rotation(ax_deg: float = 0.0, ay_deg: float = 0.0, az_deg: float = 0.0) -> np.ndarray:
    """3x3 rotation ``Rz @ Ry @ Rx`` from angles in degrees about the camera axes."""
    a, b, c = np.deg2rad([ax_deg, ay_deg, az_deg])
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class Material:
    """Blinn-Phong surface: ``diffuse`` albedo factor, ``specular`` weight (0..1), ``shininess`` exponent."""

    diffuse: float = 1.0
    specular: float = 0.05
    shininess: float = 16.0

    def __post_init__(self):
        if not (self.diffuse >= 0 and 0 <= self.specular <= 1 and self.shininess > 0):
            raise ValueError(f"Material needs diffuse >= 0, specular in [0, 1], shininess > 0, got {self}")


#: Knitted glove: matte.
GLOVE = Material(diffuse=1.0, specular=0.03, shininess=8.0)
SKIN = Material(diffuse=1.0, specular=0.12, shininess=20.0)
MATTE = Material(diffuse=1.0, specular=0.0, shininess=1.0)
PLASTIC = Material(diffuse=1.0, specular=0.35, shininess=40.0)


def _rgb(v, name: str) -> tuple[float, ...]:
    c = _vec(v, 3, name)
    if min(c) < 0 or max(c) > 255:
        raise ValueError(f"{name} must be RGB in 0..255, got {v!r}")
    return c


def _common(obj, color, label) -> None:
    object.__setattr__(obj, "color", _rgb(color, f"{type(obj).__name__}.color"))
    if not 0 <= int(label) <= 255:
        raise ValueError(f"label must be in 0..255, got {label}")
    object.__setattr__(obj, "label", int(label))


class _Primitive:
    """Interface: ``intersect(dx, dy)`` -> (z (N,), normals (N, 3)); ``bounds()``."""

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(centres (M, 3), radii (M,)) of spheres enclosing the primitive; None = unbounded."""
        raise NotImplementedError

    def intersect(self, dx: np.ndarray, dy: np.ndarray, z_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hit z-depth (inf = miss or farther than ``z_max``) and unit normals facing the camera."""
        raise NotImplementedError


@dataclass(frozen=True)
class Plane(_Primitive):
    """Infinite plane through ``point`` with ``normal`` (a wall or a table top)."""

    point: tuple = (0.0, 0.0, 1.2)
    normal: tuple = (0.0, 0.0, -1.0)
    color: tuple = (180.0, 180.0, 180.0)
    label: int = 0
    material: Material = MATTE

    def __post_init__(self):
        object.__setattr__(self, "point", _vec(self.point, 3, "Plane.point"))
        n = np.asarray(_vec(self.normal, 3, "Plane.normal"))
        if np.linalg.norm(n) == 0:
            raise ValueError("Plane.normal must be non-zero")
        object.__setattr__(self, "normal", _vec(n / np.linalg.norm(n), 3, "Plane.normal"))
        _common(self, self.color, self.label)

    def bounds(self):
        return None

    def intersect(self, dx, dy, z_max):
        n = np.asarray(self.normal)
        den = n[0] * dx + n[1] * dy + n[2]
        num = float(n @ np.asarray(self.point))
        with np.errstate(divide="ignore", invalid="ignore"):
            z = num / den
        z = np.where((z > 0) & np.isfinite(z) & (z < z_max), z, _MISS)
        # Face the camera: the viewer sees the side the ray arrives from.
        sgn = np.where(den > 0, -1.0, 1.0)[:, None]
        return z, sgn * n[None, :]


@dataclass(frozen=True)
class Sphere(_Primitive):
    """Sphere of ``radius`` metres at ``center``."""

    center: tuple = (0.0, 0.0, 1.0)
    radius: float = 0.1
    color: tuple = (200.0, 200.0, 200.0)
    label: int = 0
    material: Material = MATTE

    def __post_init__(self):
        object.__setattr__(self, "center", _vec(self.center, 3, "Sphere.center"))
        if not self.radius > 0:
            raise ValueError(f"Sphere.radius must be positive, got {self.radius}")
        object.__setattr__(self, "radius", float(self.radius))
        _common(self, self.color, self.label)

    def bounds(self):
        return np.asarray([self.center]), np.asarray([self.radius])

    def intersect(self, dx, dy, z_max):
        return _ellipsoid_hit(dx, dy, z_max, np.asarray(self.center), np.full(3, self.radius), np.eye(3))


@dataclass(frozen=True)
class Ellipsoid(_Primitive):
    """Ellipsoid with semi-axes ``radii`` (metres) along the columns of ``rotation`` (face, torso)."""

    center: tuple = (0.0, 0.0, 1.0)
    radii: tuple = (0.08, 0.11, 0.09)
    rotation: tuple = IDENTITY
    color: tuple = (200.0, 170.0, 150.0)
    label: int = 0
    material: Material = SKIN

    def __post_init__(self):
        object.__setattr__(self, "center", _vec(self.center, 3, "Ellipsoid.center"))
        r = _vec(self.radii, 3, "Ellipsoid.radii")
        if min(r) <= 0:
            raise ValueError(f"Ellipsoid.radii must be positive, got {r}")
        object.__setattr__(self, "radii", r)
        object.__setattr__(self, "rotation", _rot(self.rotation, "Ellipsoid.rotation"))
        _common(self, self.color, self.label)

    def bounds(self):
        return np.asarray([self.center]), np.asarray([max(self.radii)])

    def intersect(self, dx, dy, z_max):
        return _ellipsoid_hit(dx, dy, z_max, np.asarray(self.center), np.asarray(self.radii),
                              np.asarray(self.rotation))


@dataclass(frozen=True)
class Capsule(_Primitive):
    """Segment ``a``-``b`` swept by a sphere of ``radius`` metres (a forearm, a bottle)."""

    a: tuple = (0.0, 0.1, 0.6)
    b: tuple = (0.0, 0.3, 0.65)
    radius: float = 0.03
    color: tuple = (200.0, 160.0, 140.0)
    label: int = 0
    material: Material = SKIN

    def __post_init__(self):
        object.__setattr__(self, "a", _vec(self.a, 3, "Capsule.a"))
        object.__setattr__(self, "b", _vec(self.b, 3, "Capsule.b"))
        if not self.radius > 0:
            raise ValueError(f"Capsule.radius must be positive, got {self.radius}")
        object.__setattr__(self, "radius", float(self.radius))
        _common(self, self.color, self.label)

    def bounds(self):
        a, b = np.asarray(self.a), np.asarray(self.b)
        return np.asarray([(a + b) / 2]), np.asarray([np.linalg.norm(b - a) / 2 + self.radius])

    def intersect(self, dx, dy, z_max):
        a, b = np.asarray(self.a), np.asarray(self.b)
        z = capsule_entry(dx, dy, a, b, self.radius)
        z = np.where(z < z_max, z, _MISS)
        p = np.stack([dx * z, dy * z, z], axis=1)
        ba = b - a
        with np.errstate(invalid="ignore"):
            h = np.clip(((p - a) @ ba) / (ba @ ba), 0.0, 1.0)
            n = p - (a[None, :] + h[:, None] * ba[None, :])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
        return z, n


@dataclass(frozen=True)
class RoundedCone(_Primitive):
    """Rounded cone between ``a`` (radius ``ra``) and ``b`` (radius ``rb``), metres: a tapering forearm."""

    a: tuple = (0.0, 0.1, 0.6)
    b: tuple = (0.0, 0.3, 0.65)
    ra: float = 0.03
    rb: float = 0.04
    color: tuple = (200.0, 160.0, 140.0)
    label: int = 0
    material: Material = SKIN

    def __post_init__(self):
        object.__setattr__(self, "a", _vec(self.a, 3, "RoundedCone.a"))
        object.__setattr__(self, "b", _vec(self.b, 3, "RoundedCone.b"))
        ra, rb = float(self.ra), float(self.rb)
        if ra <= 0 or rb <= 0:
            raise ValueError(f"RoundedCone radii must be positive, got {ra}, {rb}")
        if abs(ra - rb) >= np.linalg.norm(np.subtract(self.b, self.a)):
            raise ValueError("RoundedCone: |ra - rb| must be smaller than the axis length")
        object.__setattr__(self, "ra", ra)
        object.__setattr__(self, "rb", rb)
        _common(self, self.color, self.label)

    def bounds(self):
        a, b = np.asarray(self.a), np.asarray(self.b)
        return np.asarray([(a + b) / 2]), np.asarray([np.linalg.norm(b - a) / 2 + max(self.ra, self.rb)])

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Exact SDF (N,) metres at (N, 3) points."""
        return sd_round_cone(p, np.asarray([self.a]), np.asarray([self.b]), [self.ra], [self.rb])[0]

    def intersect(self, dx, dy, z_max):
        a, b = np.asarray(self.a), np.asarray(self.b)
        z0, z1 = capsule_interval(dx, dy, a, b, max(self.ra, self.rb) + 1e-5)
        return traced_hit(self.sdf, dx, dy, z0, np.minimum(z_max, z1))


@dataclass(frozen=True)
class Box(_Primitive):
    """Box with outer half extents ``half_size`` (metres), edges rounded by ``rounding`` (clutter)."""

    center: tuple = (0.0, 0.0, 1.0)
    half_size: tuple = (0.05, 0.05, 0.05)
    rotation: tuple = IDENTITY
    rounding: float = 0.005
    color: tuple = (120.0, 120.0, 200.0)
    label: int = 0
    material: Material = PLASTIC

    def __post_init__(self):
        object.__setattr__(self, "center", _vec(self.center, 3, "Box.center"))
        h = _vec(self.half_size, 3, "Box.half_size")
        if min(h) <= 0:
            raise ValueError(f"Box.half_size must be positive, got {h}")
        object.__setattr__(self, "half_size", h)
        object.__setattr__(self, "rotation", _rot(self.rotation, "Box.rotation"))
        r = float(self.rounding)
        if not 0 <= r <= min(h):
            raise ValueError(f"Box.rounding must be in [0, min(half_size)], got {r}")
        object.__setattr__(self, "rounding", r)
        _common(self, self.color, self.label)

    def bounds(self):
        return np.asarray([self.center]), np.asarray([float(np.linalg.norm(self.half_size))])

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Exact rounded-box SDF (N,) metres at (N, 3) camera points."""
        q = (p - np.asarray(self.center)) @ np.asarray(self.rotation)
        return sd_round_box(q, np.asarray(self.half_size), self.rounding)

    def intersect(self, dx, dy, z_max):
        # A rounded box starts its trace on a slightly grown slab so the start is surely outside.
        grow = 1e-5 if self.rounding > 0 else 0.0
        z0, z1 = obb_interval(dx, dy, np.asarray(self.center), np.asarray(self.half_size) + grow,
                              np.asarray(self.rotation))
        if self.rounding == 0:
            # Sharp box: the slab entry is exact; the normal is the face whose slab was entered last.
            z = np.where(z0 < z_max, z0, _MISS)
            p = np.stack([dx * z, dy * z, z], axis=1)
            R = np.asarray(self.rotation)
            with np.errstate(invalid="ignore"):
                q = ((p - np.asarray(self.center)) @ R) / np.asarray(self.half_size)
            k = np.argmax(np.abs(np.nan_to_num(q)), axis=1)
            nl = np.zeros_like(q)
            nl[np.arange(len(q)), k] = np.sign(np.nan_to_num(q)[np.arange(len(q)), k])
            return z, nl @ R.T
        return traced_hit(self.sdf, dx, dy, z0, np.minimum(z_max, z1))


PRIMITIVE_TYPES = (Plane, Sphere, Ellipsoid, Capsule, RoundedCone, Box)


# ----------------------------------------------------------------------------- ray helpers

def _ellipsoid_hit(dx, dy, z_max, c, radii, R):
    """Analytic ray-ellipsoid (camera at the origin): z and outward unit normals."""
    d = np.stack([dx, dy, np.ones_like(dx)], axis=1) @ R / radii
    o = (-c @ R) / radii
    A = np.einsum("ij,ij->i", d, d)
    B = d @ o
    C = float(o @ o) - 1.0
    disc = B * B - A * C
    with np.errstate(invalid="ignore"):
        z = (-B - np.sqrt(disc)) / A
    z = np.where((disc >= 0) & (z > 0) & (z < z_max), z, _MISS)
    with np.errstate(invalid="ignore"):
        p = np.stack([dx * z, dy * z, z], axis=1)
        q = (p - c) @ R
        n = (q / radii ** 2) @ R.T
        n /= np.linalg.norm(n, axis=1, keepdims=True)
    return z, n


def capsule_interval(dx, dy, a, b, r, want_exit: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(entry z, exit z) of camera rays through the capsule a-b of radius ``r``; inf = miss.

    IQ's capIntersect (cylinder body, else the end sphere on that side) for both roots;
    ``want_exit=False`` skips the exit (returned as None) and clamps nothing: a ray that
    starts inside gets a finite entry <= 0, so ``isfinite(entry)`` is the hit test.
    """
    inv = 1.0 / np.sqrt(dx * dx + dy * dy + 1.0)
    rdx, rdy, rdz = dx * inv, dy * inv, inv
    ba = b - a
    oa = -a
    baba = float(ba @ ba)
    bard = ba[0] * rdx + ba[1] * rdy + ba[2] * rdz
    baoa = float(ba @ oa)
    rdoa = oa[0] * rdx + oa[1] * rdy + oa[2] * rdz
    oaoa = float(oa @ oa)
    A = np.maximum(baba - bard * bard, 1e-18)
    B = baba * rdoa - baoa * bard
    C = baba * oaoa - baoa * baoa - r * r * baba
    h = B * B - A * C
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(h)
    out = []
    for sgn in ((-1.0, 1.0) if want_exit else (-1.0,)):
        t = (-B + sgn * sq) / A
        y = baoa + t * bard
        body = (h >= 0) & (y > 0) & (y < baba)
        use_a = y <= 0
        ocx = np.where(use_a, oa[0], -b[0])
        ocy = np.where(use_a, oa[1], -b[1])
        ocz = np.where(use_a, oa[2], -b[2])
        bb = rdx * ocx + rdy * ocy + rdz * ocz
        cc = ocx * ocx + ocy * ocy + ocz * ocz - r * r
        hh = bb * bb - cc
        with np.errstate(invalid="ignore"):
            tc = -bb + sgn * np.sqrt(hh)
        t_all = np.where(body, t, np.where((h >= 0) & (hh > 0), tc, np.inf))
        out.append(t_all * rdz)  # distance along the unit ray -> z-depth
    if not want_exit:
        return out[0], None
    entry, exit_ = out
    miss = ~np.isfinite(entry) | ~np.isfinite(exit_) | (exit_ <= 0)
    entry = np.where(miss, np.inf, np.maximum(entry, 0.0))
    exit_ = np.where(miss, np.inf, exit_)
    return entry, exit_


def capsule_entry(dx, dy, a, b, r) -> np.ndarray:
    """Entry z-depth (inf = miss) of camera rays into the capsule a-b of radius ``r``."""
    return capsule_interval(dx, dy, a, b, r)[0]


def obb_interval(dx, dy, c, half, R) -> tuple[np.ndarray, np.ndarray]:
    """(entry z, exit z) of camera rays through an oriented box (inf, inf = miss)."""
    d = np.stack([dx, dy, np.ones_like(dx)], axis=1) @ R
    o = -c @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (-half - o) * inv
        t2 = (half - o) * inv
    tn = np.nanmax(np.minimum(t1, t2), axis=1)
    tf = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tn <= tf) & (tf > 0)
    tn = np.where(hit, np.maximum(tn, 0.0), np.inf)
    tf = np.where(hit, tf, np.inf)
    return tn, tf


def sphere_trace(sdf, dx, dy, z0, z_max, *, eps=1e-6, accept=1e-4, max_iter=40, secant_below=2e-3,
                 with_index=False, z_min=0.0):
    """March camera rays from z-depth ``z0`` on ``sdf`` (metres) until ``|sdf| < eps``.

    ``z0`` must lie in front of the surface (inf = no hit); rays stop as misses past
    ``z_max`` (scalar or per ray). Far from the surface a step is the SDF value (sphere
    tracing, safe for a 1-Lipschitz field); within ``secant_below`` metres it is a secant
    step on the last two samples, clamped to 4 sphere steps, which converges superlinearly
    on oblique surfaces where plain sphere tracing crawls. Rays still unconverged after
    ``max_iter`` steps count as hits if ``|sdf| < accept``; the others (crawling past a
    near miss) are scanned at <= 1 mm spacing for a sign change and refined there. With ``with_index`` the field
    is called as ``sdf(points, ray_indices)`` (for per-ray candidate sets). Rays stepping back
    in front of ``z_min`` (they started inside a surface cut by the near plane) are dropped
    as misses. Returns z (inf = miss).
    """
    n = len(dx)
    z = np.where(np.isfinite(z0), z0, np.inf)
    zmax = np.broadcast_to(np.asarray(z_max, dtype=np.float64), (n,))
    inv = 1.0 / np.sqrt(dx * dx + dy * dy + 1.0)  # z-depth per metre along the ray
    hit = np.zeros(n, dtype=bool)
    active = np.flatnonzero(np.isfinite(z) & (z < zmax))
    last = np.full(n, np.inf)
    z_prev = np.full(n, np.nan)
    s_prev = np.full(n, np.nan)
    for _ in range(max_iter):
        if active.size == 0:
            break
        za = z[active]
        p = np.stack([dx[active] * za, dy[active] * za, za], axis=1)
        s = sdf(p, active) if with_index else sdf(p)
        step = s * inv[active]
        sp, zp = s_prev[active], z_prev[active]
        ds = sp - s
        use = (np.abs(s) < secant_below) & (ds * s > 0) & (np.abs(ds) > 1e-12)
        if np.any(use):
            with np.errstate(divide="ignore", invalid="ignore"):
                sec = s * (za - zp) / ds
            lim = 4.0 * np.abs(step)
            step = np.where(use, np.clip(sec, -lim, lim), step)
        s_prev[active] = s
        z_prev[active] = za
        za = za + step
        z[active] = za
        last[active] = s
        conv = np.abs(s) < eps
        hit[active[conv]] = True
        active = active[~conv & (za < zmax[active]) & (za > z_min)]
    ok = np.abs(last[active]) < accept
    hit[active[ok]] = True
    rest = active[~ok]
    if rest.size:
        # Rays that crawl past a near-miss (a grazing silhouette in front of the real hit)
        # would need hundreds of tiny sphere steps: scan them instead, at most 1 mm apart.
        # Start 10 mm back: a clamped secant step (<= 8 mm) may have overshot into the surface.
        back = np.maximum(z[rest] - 0.01, z0[rest])
        zr, found = _scan_for_crossing(sdf, with_index, rest, dx[rest], dy[rest], back, zmax[rest], eps)
        z[rest] = zr
        hit[rest] = found
    return np.where(hit & (z < zmax) & (z > z_min), z, np.inf)


def _scan_for_crossing(sdf, with_index, idx, dx, dy, z_start, z_end, eps, n_samples=106, max_span=0.106,
                       n_refine=30):
    """First sign change of ``sdf`` on each ray between ``z_start`` and ``z_end`` (capped to
    ``max_span`` metres), refined by Illinois regula falsi. Returns (z, found)."""
    n = len(idx)
    span = np.minimum(z_end - z_start, max_span)
    span = np.where(np.isfinite(span) & (span > 0), span, 0.0)
    t = np.linspace(0.0, 1.0, n_samples)
    zs = z_start[:, None] + span[:, None] * t[None, :]  # (n, S)
    pts = np.stack([dx[:, None] * zs, dy[:, None] * zs, zs], axis=-1).reshape(-1, 3)
    vals = (sdf(pts, np.repeat(idx, n_samples)) if with_index else sdf(pts)).reshape(n, n_samples)
    inside = vals <= 0
    found = inside.any(axis=1) & (span > 0)
    first = np.argmax(inside, axis=1)
    z_out = np.full(n, np.inf)
    rows = np.flatnonzero(found & (first > 0))
    z_out[found & (first == 0)] = z_start[found & (first == 0)]
    if rows.size == 0:
        return z_out, found
    a, b = zs[rows, first[rows] - 1], zs[rows, first[rows]]
    fa, fb = vals[rows, first[rows] - 1], vals[rows, first[rows]]
    side = np.zeros(rows.size)
    r_idx = idx[rows]
    for _ in range(n_refine):
        c = b - fb * (b - a) / (fb - fa)
        p = np.stack([dx[rows] * c, dy[rows] * c, c], axis=1)
        fc = sdf(p, r_idx) if with_index else sdf(p)
        pos = fc > 0
        # Illinois: halve the stale end's value when the same end is kept twice.
        a, fa, b, fb = (np.where(pos, c, a), np.where(pos, fc, np.where(side > 0, fa * 0.5, fa)),
                        np.where(pos, b, c), np.where(pos, np.where(side < 0, fb * 0.5, fb), fc))
        side = np.where(pos, -1.0, 1.0)
        if np.all(np.abs(fc) < eps):
            break
    z_out[rows] = c
    return z_out, found


def traced_hit(sdf, dx, dy, z0, z_max, normal_eps: float = 1e-4):
    """Sphere-trace ``sdf`` from the proxy entry ``z0`` up to ``z_max`` (proxy exit or z-buffer);
    returns (z, unit normals by eq. 5)."""
    z = sphere_trace(sdf, dx, dy, z0, z_max)
    n = np.full((len(dx), 3), np.nan)
    ok = np.flatnonzero(np.isfinite(z))
    if ok.size:
        p = np.stack([dx[ok] * z[ok], dy[ok] * z[ok], z[ok]], axis=1)
        n[ok] = sdf_normals_fn(sdf, p, normal_eps)
    return z, n
