"""Clean RGBD + label renderer for scenes of SDF hands and analytic primitives.

Method (see docs/adr/0001): every object is intersected only inside the image rectangle
its bounding spheres project to. Spheres, ellipsoids, capsules and planes use exact
analytic ray intersections; rounded boxes and rounded cones start at the entry of a
conservative proxy (box slab / capsule) and are sphere-traced on their exact SDF. Hands
start at the nearest entry into a union of proxies that contains the smooth-min hand (a
capsule of the larger radius per phalanx and a box around the palm, each grown by the
smooth-min bulge k/4) and are then sphere-traced on the TRUE hand SDF, so their depth lies
on that surface to ~1e-6 m. A z-buffer keeps the nearest surface per pixel; a pixel's label,
colour and normal come from that surface. Shading is Blinn-Phong from the surface normals
(hands: central differences of the SDF, thesis eq. 5).

Output depth is z-depth in metres (float32, NaN = no surface); pixel (row i, column j) is the
ray through (u = j, v = i), the convention of ``Intrinsics.backproject``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.synth.hand import DUMMY_CONE, N_CONES, HandGeometry, HandShape, hand_geometry
from glovelabel.synth.hand import hand_sdf_candidates, nearest_cones, sdf_normals_fn
from glovelabel.synth.hand import _palm_box
from glovelabel.synth.primitives import GLOVE, PRIMITIVE_TYPES, Material, _rgb, _vec, capsule_interval, obb_interval
from glovelabel.synth.primitives import sphere_trace

#: Nearest depth the camera renders, metres: surfaces closer than this are clipped.
Z_NEAR = 0.05


@dataclass(frozen=True)
class HandInstance:
    """One hand in a scene: 26 parameters ``theta`` (see ``synth.hand``), shape, side,
    glove colour (RGB 0..255) and the label it writes (1 left, 2 right)."""

    theta: tuple
    shape: HandShape = field(default_factory=HandShape.default)
    side: str = "left"
    glove_rgb: tuple = (40.0, 200.0, 60.0)
    label: int | None = None
    material: Material = GLOVE

    def __post_init__(self):
        object.__setattr__(self, "theta", _vec(self.theta, 26, "HandInstance.theta"))
        if self.side not in ("left", "right"):
            raise ValueError(f"HandInstance.side must be 'left' or 'right', got {self.side!r}")
        object.__setattr__(self, "glove_rgb", _rgb(self.glove_rgb, "HandInstance.glove_rgb"))
        label = (1 if self.side == "left" else 2) if self.label is None else int(self.label)
        if not 0 <= label <= 255:
            raise ValueError(f"HandInstance.label must be in 0..255, got {label}")
        object.__setattr__(self, "label", label)

    @property
    def color(self) -> tuple:
        return self.glove_rgb

    def geometry(self) -> HandGeometry:
        """The posed hand (joints, SDF pieces), camera space, metres."""
        return hand_geometry(np.asarray(self.theta), self.shape, self.side)


@dataclass(frozen=True)
class Light:
    """Directional light. ``direction`` points FROM the surface TOWARDS the light, camera space.

    Shading: ``albedo * (ambient + diffuse_intensity * max(n.l, 0)) + 255 * specular_intensity
    * material.specular * max(n.h, 0) ^ shininess`` (Blinn-Phong, h = half vector to the viewer).
    """

    direction: tuple = (0.35, -0.5, -1.0)
    ambient: float = 0.35
    diffuse_intensity: float = 0.7
    specular_intensity: float = 1.0

    def __post_init__(self):
        d = np.asarray(_vec(self.direction, 3, "Light.direction"))
        if np.linalg.norm(d) == 0:
            raise ValueError("Light.direction must be non-zero")
        object.__setattr__(self, "direction", _vec(d / np.linalg.norm(d), 3, "Light.direction"))


@dataclass(frozen=True)
class Scene:
    """Hands (tuple of HandInstance), other primitives (Plane, Sphere, ...) and one light."""

    hands: tuple = ()
    primitives: tuple = ()
    light: Light = field(default_factory=Light)

    def __post_init__(self):
        object.__setattr__(self, "hands", tuple(self.hands))
        object.__setattr__(self, "primitives", tuple(self.primitives))
        for h in self.hands:
            if not isinstance(h, HandInstance):
                raise TypeError(f"Scene.hands must hold HandInstance, got {type(h).__name__}")
        for p in self.primitives:
            if not isinstance(p, PRIMITIVE_TYPES):
                raise TypeError(f"Scene.primitives: unsupported primitive {type(p).__name__}")
        sides = [h.side for h in self.hands]
        if len(set(sides)) != len(sides):
            raise ValueError(f"Scene: at most one hand per side, got {sides}")


@dataclass(frozen=True, eq=False)
class RenderResult:
    """Clean rendering at the intrinsics' resolution H x W.

    - ``depth`` float32 (H, W) z-depth metres, NaN where no surface.
    - ``labels`` uint8 (H, W): label of the visible surface (0 background, 1 left, 2 right).
    - ``color`` uint8 (H, W, 3) RGB, or None when rendered with ``want_color=False``.
    - ``normals`` float32 (H, W, 3) unit camera-space normals facing the camera (NaN where no
      surface), or None when neither colour nor normals were asked for.
    - ``object_ids`` int16 (H, W): -1 none, i < len(primitives) primitive i, else
      len(primitives) + hand index.
    - ``joints`` side -> (21, 3) float64 metres; ``joints_uv`` side -> (21, 2) pixels (u, v).
    """

    depth: np.ndarray
    labels: np.ndarray
    color: np.ndarray | None
    normals: np.ndarray | None
    object_ids: np.ndarray
    joints: dict
    joints_uv: dict
    intrinsics: Intrinsics


def _project_bbox(intr: Intrinsics, centres: np.ndarray, radii: np.ndarray):
    """Pixel rectangle (i0, i1, j0, j1), end-exclusive, covering spheres; None if off-image or behind."""
    c = np.asarray(centres, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    keep = c[:, 2] + r > Z_NEAR
    if not np.any(keep):
        return None
    c, r = c[keep], r[keep]
    if np.any(c[:, 2] - r <= Z_NEAR):
        return 0, intr.height, 0, intr.width  # straddles the near plane: no tight bound
    # The 8 corners of each sphere's axis-aligned cube; their projections bound the sphere's.
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    corners = (c[:, None, :] + signs[None] * r[:, None, None]).reshape(-1, 3)
    uv = intr.project(corners)
    j0 = max(int(np.floor(uv[:, 0].min())), 0)
    j1 = min(int(np.ceil(uv[:, 0].max())) + 1, intr.width)
    i0 = max(int(np.floor(uv[:, 1].min())), 0)
    i1 = min(int(np.ceil(uv[:, 1].max())) + 1, intr.height)
    if j0 >= j1 or i0 >= i1:
        return None
    return i0, i1, j0, j1


def _hand_hit(geom: HandGeometry, intr: Intrinsics, box, z_max: np.ndarray):
    """Hits of the camera rays of pixel rectangle ``box`` on the hand SDF.

    Returns (z (n,) inf = miss, unit normals (n, 3)) for the raveled rectangle. Each phalanx
    is tested only inside the image rectangle its bounding sphere projects to, twice: a
    capsule grown by the smooth-min bulge k/4 (its entry is a safe start for the trace: the
    hand lies inside the union of these) and one grown by 2k (rays missing it never come
    within 2k of that cone, so it is left out of their SDF, see ``hand_sdf_candidates``).
    """
    i0, i1, j0, j1 = box
    ray_x = (np.arange(j0, j1, dtype=np.float64) - intr.cx) / intr.fx
    ray_y = (np.arange(i0, i1, dtype=np.float64) - intr.cy) / intr.fy
    z0, z1, cand = _proxy_intervals(geom, intr, box, ray_x, ray_y)
    n = len(ray_x) * len(ray_y)
    z0, z1, cand = z0.reshape(-1), z1.reshape(-1), cand.reshape(N_CONES, n)
    # A ray leaves the hand for good once it is past every proxy it entered.
    zlim = np.minimum(z_max, z1)
    live = np.flatnonzero(np.isfinite(z0) & (z0 < zlim))
    z = np.full(n, np.inf)
    normals = np.full((n, 3), np.nan)
    if live.size == 0:
        return z, normals
    # Per live ray, the list of candidate cones, padded with the far-away dummy cone.
    cl = cand[:, live]
    k = max(int(cl.sum(axis=0).max()), 1)
    order = np.argsort(~cl, axis=0, kind="stable")[:k]
    lists = np.where(np.take_along_axis(cl, order, axis=0), order, DUMMY_CONE)
    jj, ii = np.meshgrid(ray_x, ray_y)
    dx, dy = jj.ravel()[live], ii.ravel()[live]
    counts = np.maximum(cl.sum(axis=0), 1)

    def sdf(p, idx):
        return _sdf_bucketed(p, geom, lists[:, idx], counts[idx], k)

    zl = sphere_trace(sdf, dx, dy, np.maximum(z0[live], Z_NEAR), zlim[live], with_index=True, z_min=Z_NEAR)
    ok = np.flatnonzero(np.isfinite(zl))
    if ok.size:
        p = np.stack([dx[ok] * zl[ok], dy[ok] * zl[ok], zl[ok]], axis=1)
        normals[live[ok]] = _hit_normals(p, geom, lists[:, ok], counts[ok])
    z[live] = zl
    return z, normals


def _proxy_intervals(geom: HandGeometry, intr: Intrinsics, box, ray_x: np.ndarray, ray_y: np.ndarray):
    """Per ray of ``box``: entry depth into the union of the grown proxies (z0, inf = none),
    exit depth from them (z1, metres) and which cones it passes within 2k of (cand, N_CONES x
    hb x wb). The palm proxy is an oriented box; each phalanx a capsule."""
    i0, i1, j0, j1 = box
    hb, wb = i1 - i0, j1 - j0
    s = geom.shape
    grow = 0.25 * s.blend_k + 1e-4
    reach = 2.0 * s.blend_k + 1e-4
    z0 = np.full((hb, wb), np.inf)
    z1 = np.zeros((hb, wb))
    cand = np.zeros((N_CONES, hb, wb), dtype=bool)

    def sub_grid(centre, radius):
        r = _project_bbox(intr, centre[None], np.array([radius]))
        if r is None:
            return None
        a0, a1, b0, b1 = max(r[0], i0) - i0, min(r[1], i1) - i0, max(r[2], j0) - j0, min(r[3], j1) - j0
        if a0 >= a1 or b0 >= b1:
            return None
        dxs, dys = np.meshgrid(ray_x[b0:b1], ray_y[a0:a1])
        return (slice(a0, a1), slice(b0, b1)), dxs.ravel(), dys.ravel()

    def merge(sl, sel, e, x):
        zz0, zz1 = z0[sl], z1[sl]
        flat0, flat1 = zz0.reshape(-1), zz1.reshape(-1)
        flat0[sel] = np.minimum(flat0[sel], e)
        flat1[sel] = np.where(np.isfinite(x), np.maximum(flat1[sel], x), flat1[sel])
        z0[sl], z1[sl] = flat0.reshape(zz0.shape), flat1.reshape(zz1.shape)

    # Palm proxy: oriented box around the rounded palm box (a mirrored frame is still an
    # orthonormal basis, which is all the slab test needs).
    pc, ph = _palm_box(s)
    centre = geom.origin + geom.to_camera @ pc
    g = sub_grid(centre, float(np.linalg.norm(ph + grow)))
    if g is not None:
        sl, dxs, dys = g
        e, x = obb_interval(dxs, dys, centre, ph + grow, geom.to_camera)
        merge(sl, np.arange(len(dxs)), e, x)
    for m in range(N_CONES):
        a, b = geom.cone_a[m], geom.cone_b[m]
        R = max(geom.cone_ra[m], geom.cone_rb[m])
        g = sub_grid(0.5 * (a + b), 0.5 * float(np.linalg.norm(b - a)) + R + reach)
        if g is None:
            continue
        sl, dxs, dys = g
        near = np.isfinite(capsule_interval(dxs, dys, a, b, R + reach, want_exit=False)[0])
        if not near.any():
            continue
        cm = cand[m][sl].reshape(-1)
        cm[near] = True
        cand[m][sl] = cm.reshape(cand[m][sl].shape)
        sel = np.flatnonzero(near)
        e, x = capsule_interval(dxs[sel], dys[sel], a, b, R + grow)
        merge(sl, sel, e, x)
    return z0, z1, cand


def _sdf_bucketed(p: np.ndarray, geom: HandGeometry, cones: np.ndarray, c: np.ndarray, k: int) -> np.ndarray:
    """The hand SDF at points ``p`` (n, 3) over each point's candidate ``cones`` (rows) of
    which the first ``c`` are real; ``k`` the longest list."""
    # Rays differ a lot in how many cones they pass near (1 to ~9): evaluate buckets of
    # similar counts with just as many list rows, instead of padding all rays to the longest.
    if len(c) < 2048:
        return hand_sdf_candidates(p, geom, cones[:int(c.max())], fast=True)
    out = np.empty(len(c))
    lo = 0
    for hi in (2, 3, 4, 6, k):
        sel = np.flatnonzero((c > lo) & (c <= hi))
        if sel.size:
            out[sel] = hand_sdf_candidates(p[sel], geom, cones[:hi, sel], fast=True)
        lo = hi
        if hi >= k:
            break
    return out


def _hit_normals(p: np.ndarray, geom: HandGeometry, lists: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Unit SDF normals (n, 3) at surface points ``p`` (n, 3), from each point's candidate
    cone ``lists`` (rows) of which the first ``counts`` are real."""
    # Central differences (eq. 5) with eps = 0.1 mm only see cones within 2 eps of the
    # nearest one; the two nearest cover the ties where consecutive phalanges meet.
    near2 = lists[:2].copy()
    many = np.flatnonzero(counts > 2)  # rays with <= 2 candidates need no search
    if many.size:
        kk = int(counts[many].max())
        near2[:, many] = nearest_cones(p[many], geom, lists[:kk, many], 2)
    probe_cones = np.tile(near2, (1, 6))  # sdf_normals_fn probes 6 offsets per point, offset-major
    return sdf_normals_fn(lambda q: hand_sdf_candidates(q, geom, probe_cones, fast=True), p)


def render(scene: Scene, intr: Intrinsics, *, want_color: bool = True, want_normals: bool = False) -> RenderResult:
    """Render ``scene`` through pinhole ``intr`` into clean depth (m), labels, colour and normals.

    Deterministic: the same inputs give bit-identical outputs.
    """
    H, W = intr.height, intr.width
    need_n = want_color or want_normals
    zbuf = np.full((H, W), np.inf)
    ids = np.full((H, W), -1, dtype=np.int16)
    nbuf = np.full((H, W, 3), np.nan, dtype=np.float32) if need_n else None
    objects = list(scene.primitives) + list(scene.hands)
    n_prim = len(scene.primitives)
    geoms = [h.geometry() for h in scene.hands]
    ray_x = (np.arange(W, dtype=np.float64) - intr.cx) / intr.fx
    ray_y = (np.arange(H, dtype=np.float64) - intr.cy) / intr.fy

    for k, obj in enumerate(objects):
        if k < n_prim:
            b = obj.bounds()
            box = (0, H, 0, W) if b is None else _project_bbox(intr, *b)
        else:
            box = _project_bbox(intr, *geoms[k - n_prim].bounding_spheres())
        if box is None:
            continue
        i0, i1, j0, j1 = box
        shape = (i1 - i0, j1 - j0)
        zcur = zbuf[i0:i1, j0:j1].ravel()
        if k < n_prim:
            dx = np.broadcast_to(ray_x[None, j0:j1], shape).ravel()
            dy = np.broadcast_to(ray_y[i0:i1, None], shape).ravel()
            z, n = obj.intersect(dx, dy, zcur)
        else:
            z, n = _hand_hit(geoms[k - n_prim], intr, box, zcur)
        win = (z < zcur) & (z >= Z_NEAR)
        if not np.any(win):
            continue
        w2 = win.reshape(shape)
        zbuf[i0:i1, j0:j1][w2] = z[win]
        ids[i0:i1, j0:j1][w2] = k
        if need_n:
            nbuf[i0:i1, j0:j1][w2] = n[win]

    valid = np.isfinite(zbuf)
    depth = np.where(valid, zbuf, np.nan).astype(np.float32)
    lab_of = np.array([o.label for o in objects] + [0], dtype=np.uint8)
    labels = lab_of[ids]  # id -1 indexes the trailing 0
    color = _shade(scene, objects, ids, nbuf, ray_x, ray_y) if want_color else None
    joints = {h.side: g.joints.copy() for h, g in zip(scene.hands, geoms, strict=True)}
    joints_uv = {s: intr.project(j) for s, j in joints.items()}
    return RenderResult(
        depth=depth, labels=labels, color=color, normals=nbuf,
        object_ids=ids, joints=joints, joints_uv=joints_uv, intrinsics=intr,
    )


def _shade(scene: Scene, objects, ids, nbuf, ray_x, ray_y) -> np.ndarray:
    """Blinn-Phong colour (uint8 RGB) per pixel from the visible object's colour and normal."""
    f32 = np.float32
    lt = scene.light
    Lx, Ly, Lz = (f32(v) for v in lt.direction)
    # Per-object tables with a trailing all-zero entry that id -1 (no surface) indexes.
    albedo = np.array([np.asarray(o.color) * o.material.diffuse for o in objects] + [[0.0, 0.0, 0.0]], dtype=f32)
    spec = np.array([o.material.specular for o in objects] + [0.0], dtype=f32) * f32(255.0 * lt.specular_intensity)
    shin = np.array([o.material.shininess for o in objects] + [1.0], dtype=f32)
    rx = ray_x.astype(f32)[None, :]
    ry = ray_y.astype(f32)[:, None]
    inv = 1.0 / np.sqrt(rx * rx + ry * ry + f32(1.0))
    hx, hy, hz = Lx - rx * inv, Ly - ry * inv, Lz - inv  # light + view direction (unnormalised)
    hn = 1.0 / np.sqrt(hx * hx + hy * hy + hz * hz)
    valid = ids >= 0
    nx, ny, nz = (np.where(valid, nbuf[..., c], f32(0.0)) for c in range(3))
    ndl = nx * Lx + ny * Ly + nz * Lz
    ndh = np.clip((nx * hx + ny * hy + nz * hz) * hn, f32(0.0), f32(1.0))
    highlight = np.where(ndl > 0, spec[ids] * ndh ** shin[ids], f32(0.0))
    shade = f32(lt.ambient) + f32(lt.diffuse_intensity) * np.clip(ndl, f32(0.0), f32(1.0))
    rgb = albedo[ids] * shade[..., None] + highlight[..., None]
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
