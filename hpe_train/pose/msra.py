"""MSRA15 (Sun et al. 2015) reader and importer into pose shards (DESIGN §7).

Layout: ``ROOT/P0..P8/<gesture>/NNNNNN_depth.bin`` plus ``<gesture>/joint.txt``.

* ``NNNNNN_depth.bin``: six little-endian uint32 (width, height, left, top, right, bottom;
  the box is [left, right) x [top, bottom)), then (right-left)*(bottom-top) float32 depths in
  millimetres, row-major; the image outside the box is 0 (invalid).
* ``joint.txt``: the frame count N, then N lines of 63 floats (21 joints x xyz, mm). The
  stored z is negative (we negate it); the sign of y is detected on the data.

Joints are returned in the canonical camera convention of this project: millimetres,
x right, y DOWN (matching image rows), z forward (positive), so ``v = cy + fy * y / z``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from glovelabel.camera import Intrinsics
from glovelabel.joints import FINGER_JOINTS, JOINT_NAMES, N_JOINTS, PALM_JOINTS  # noqa: F401  (re-exported)
from glovelabel.errors import ConfigError, InputError

#: Gesture folder names in MSRA15, in the order used for gesture ids.
GESTURES: tuple[str, ...] = ("1", "2", "3", "4", "5", "6", "7", "8", "9",
                             "I", "IP", "L", "MP", "RP", "T", "TIP", "Y")
SUBJECTS: tuple[str, ...] = tuple(f"P{i}" for i in range(9))
#: MSRA15 intrinsics (pixels at 320 x 240).
MSRA_INTRINSICS = Intrinsics(241.42, 241.42, 160.0, 120.0, 320, 240)

_HEADER_BYTES = 24
_BIN_RE = re.compile(r"^(\d+)_depth\.bin$")
#: A y convention "fits" when the projected joint centroid lies within this many hand radii of
#: the depth's pixel centroid (median over sampled frames) ... Joints are not spread evenly over
#: the visible hand (16 of 21 are on the fingers; the wrist and forearm add depth but few
#: joints), so offsets of half a radius are normal on MSRA-like data.
Y_FIT_MAX_R = 0.75
#: ... and at least this fraction of the projected joints land on (within 3 px of) the hand.
Y_FIT_MIN_ON = 0.8


@dataclass(frozen=True)
class BinHeader:
    """Header of one ``*_depth.bin``: image size and the [left, right) x [top, bottom) box (pixels)."""

    width: int
    height: int
    left: int
    top: int
    right: int
    bottom: int


@dataclass(frozen=True)
class GestureFolder:
    """One validated gesture folder: its depth files (sorted by frame number) and joints."""

    subject: str
    gesture: str
    path: Path
    bins: tuple[Path, ...]
    joints_raw: np.ndarray  # (N, 21, 3) float32 mm as stored (z negative, y sign unknown)


def read_bin_header(path: str | os.PathLike) -> BinHeader:
    """Read and check the 24-byte header and the file size of one MSRA ``*_depth.bin``."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(_HEADER_BYTES)
    except OSError as e:
        raise InputError(path, f"cannot read: {e.strerror or e}") from None
    if len(head) < _HEADER_BYTES:
        raise InputError(path, f"truncated: {size} bytes, the header alone is {_HEADER_BYTES}")
    h = BinHeader(*(int(v) for v in np.frombuffer(head, dtype="<u4")))
    if h.width == 0 or h.height == 0 or h.width > 4096 or h.height > 4096:
        raise InputError(path, f"implausible image size {h.width}x{h.height} in the header")
    if not (h.left < h.right <= h.width and h.top < h.bottom <= h.height):
        raise InputError(path, f"box [left {h.left}, right {h.right}) x [top {h.top}, bottom {h.bottom}) "
                               f"does not fit the {h.width}x{h.height} image")
    expected = _HEADER_BYTES + 4 * (h.right - h.left) * (h.bottom - h.top)
    if size < expected:
        raise InputError(path, f"truncated: {size} bytes, the header's box needs {expected}")
    if size > expected:
        raise InputError(path, f"{size - expected} unexpected bytes after the depth box ({expected} expected)")
    return h


def read_depth_bin(path: str | os.PathLike) -> np.ndarray:
    """Read one ``*_depth.bin`` into a full (height, width) float32 image in mm, 0 = invalid."""
    h = read_bin_header(path)
    bw, bh = h.right - h.left, h.bottom - h.top
    box = np.fromfile(path, dtype="<f4", offset=_HEADER_BYTES, count=bw * bh).reshape(bh, bw)
    img = np.zeros((h.height, h.width), np.float32)
    img[h.top:h.bottom, h.left:h.right] = box
    # Some MSRA files hold NaN or negative values in the box; treat them as invalid like 0.
    img[~np.isfinite(img) | (img < 0)] = 0.0
    return img


def read_joint_txt(path: str | os.PathLike) -> np.ndarray:
    """Parse ``joint.txt`` into (N, 21, 3) float32 mm exactly as stored (z negative).

    Errors name the line: ``joint.txt:17: expected 63 numbers, got 62``.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="ascii", errors="replace").splitlines()
    except OSError as e:
        raise InputError(path, f"cannot read: {e.strerror or e}") from None
    # Trailing blank lines are common in hand-edited files; blank lines inside are not allowed.
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise InputError(path, "empty file (expected the frame count N on line 1)")
    try:
        n = int(lines[0].strip())
    except ValueError:
        raise InputError(f"{path}:1", f"expected the frame count N, got {lines[0].strip()[:40]!r}") from None
    if n <= 0:
        raise InputError(f"{path}:1", f"frame count must be positive, got {n}")
    if len(lines) - 1 != n:
        raise InputError(path, f"line 1 says {n} frames but {len(lines) - 1} joint lines follow")
    out = np.empty((n, N_JOINTS * 3), np.float32)
    for i, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if len(parts) != N_JOINTS * 3:
            raise InputError(f"{path}:{i}", f"expected {N_JOINTS * 3} numbers, got {len(parts)}")
        try:
            out[i - 2] = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise InputError(f"{path}:{i}", f"not a number: {bad[:40]!r}") from None
        if not np.isfinite(out[i - 2]).all():
            raise InputError(f"{path}:{i}", "non-finite value (nan or inf)")
    return out.reshape(n, N_JOINTS, 3)


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def canonical_joints(joints_raw: np.ndarray, y_convention: str) -> np.ndarray:
    """Stored MSRA joints (z negative) -> canonical camera mm (x right, y down, z positive).

    ``y_convention`` is the convention of the stored y: ``"up"`` (v = cy - f*y/z) or ``"down"``.
    """
    if y_convention not in ("up", "down"):
        raise ConfigError(f"y convention must be 'up' or 'down', got {y_convention!r}")
    j = np.array(joints_raw, dtype=np.float32, copy=True)
    j[..., 2] = -j[..., 2]
    if y_convention == "up":
        j[..., 1] = -j[..., 1]
    return j


def list_subjects(root: str | os.PathLike) -> list[str]:
    """Subject folders (``P<k>``) under ``root``, sorted numerically."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "not a directory (expected the MSRA15 root holding P0..P8)")
    subs = [p.name for p in root.iterdir() if p.is_dir() and re.fullmatch(r"P\d+", p.name)]
    if not subs:
        raise InputError(root, "no subject folders P0..P8 found")
    return sorted(subs, key=lambda s: int(s[1:]))


def scan_subject(root: str | os.PathLike, subject: str) -> list[GestureFolder]:
    """Validate one subject's gesture folders: joint.txt and every .bin header/size (no depth read)."""
    sdir = Path(root) / subject
    if not sdir.is_dir():
        raise InputError(sdir, "subject folder missing")
    gestures = [g for g in GESTURES if (sdir / g).is_dir()]
    unknown = sorted(p.name for p in sdir.iterdir() if p.is_dir() and p.name not in GESTURES)
    if unknown:
        raise InputError(sdir / unknown[0], f"unknown gesture folder (MSRA15 has {', '.join(GESTURES)})")
    if not gestures:
        raise InputError(sdir, f"no gesture folders (expected some of {', '.join(GESTURES)})")
    out = []
    for g in gestures:
        gdir = sdir / g
        jt = gdir / "joint.txt"
        if not jt.is_file():
            raise InputError(jt, "missing")
        joints = read_joint_txt(jt)
        bins = sorted((p for p in gdir.iterdir() if _BIN_RE.match(p.name)),
                      key=lambda p: int(_BIN_RE.match(p.name).group(1)))
        numbers = [int(_BIN_RE.match(p.name).group(1)) for p in bins]
        if numbers != list(range(len(bins))):
            missing = sorted(set(range(max(numbers, default=-1) + 1)) - set(numbers))
            where = gdir / (f"{missing[0]:06d}_depth.bin" if missing else "")
            raise InputError(where, "depth file missing (frames must be numbered 000000.. without gaps)")
        if len(bins) != len(joints):
            raise InputError(jt, f"has {len(joints)} frames but {gdir} holds {len(bins)} *_depth.bin files")
        for b in bins:
            h = read_bin_header(b)
            if (h.width, h.height) != (MSRA_INTRINSICS.width, MSRA_INTRINSICS.height):
                raise InputError(b, f"image is {h.width}x{h.height}; MSRA15 is "
                                    f"{MSRA_INTRINSICS.width}x{MSRA_INTRINSICS.height}")
        out.append(GestureFolder(subject, g, gdir, tuple(bins), joints))
    return out


@dataclass(frozen=True)
class YFit:
    """Result of the y-sign check: median pixel distance under each convention."""

    convention: str  # "up", "down" or "ambiguous" (both fit equally well)
    err_up_px: float
    err_down_px: float
    frames: int


def depth_com_px(depth_mm: np.ndarray) -> tuple[float, float] | None:
    """Pixel centroid (u = column, v = row) of the valid (> 0) depth pixels, or None if none."""
    vs, us = np.nonzero(depth_mm > 0)
    if len(us) == 0:
        return None
    return float(us.mean()), float(vs.mean())


def detect_y_convention(depths_mm: list[np.ndarray], joints_raw: np.ndarray,
                        intr: Intrinsics = MSRA_INTRINSICS, where: str | os.PathLike | None = None) -> YFit:
    """Decide the stored y sign by projecting the joints both ways (DESIGN §7).

    ``depths_mm``: sample frames (mm, 0 invalid); ``joints_raw``: their stored joints (K, 21, 3).
    Under v = cy - f*y/z ("up") and v = cy + f*y/z ("down"), the centroid of the projected joints
    is compared with the depth image's pixel centroid, in units of the hand's radius r
    (sqrt(valid pixels / pi)), and the fraction of joints landing on the hand is counted. A
    convention fits when the median distance is <= Y_FIT_MAX_R * r and >= Y_FIT_MIN_ON of the
    joints land on the hand; of two that fit, the nearer centroid wins if clearly nearer.
    Raises InputError naming ``where`` if neither fits.
    """
    e = {"up": [], "down": []}
    on = {"up": [], "down": []}
    px = {"up": [], "down": []}
    for d, j in zip(depths_mm, joints_raw, strict=True):
        c = depth_com_px(d)
        if c is None:
            continue
        x, y, z = j[:, 0].astype(np.float64), j[:, 1].astype(np.float64), -j[:, 2].astype(np.float64)
        if (z <= 0).any():
            continue
        r = np.sqrt((d > 0).sum() / np.pi)
        u = intr.fx * x / z + intr.cx
        for name, v in (("up", intr.cy - intr.fy * y / z), ("down", intr.cy + intr.fy * y / z)):
            dist = float(np.hypot(u.mean() - c[0], v.mean() - c[1]))
            px[name].append(dist)
            e[name].append(dist / r)
            on[name].append(_on_hand(d, u, v))
    if not e["up"]:
        raise InputError(where, "cannot check the y convention: no frame with valid depth and z < 0 joints")
    med = {k: float(np.median(v)) for k, v in e.items()}
    frac = {k: float(np.mean(v)) for k, v in on.items()}
    dist = {k: float(np.median(v)) for k, v in px.items()}
    fits = [k for k in ("up", "down") if med[k] <= Y_FIT_MAX_R and frac[k] >= Y_FIT_MIN_ON]
    detail = (f"projected joint centroid is {dist['up']:.1f} px (y up) / {dist['down']:.1f} px (y down) from the "
              f"depth centre of mass, {100 * frac['up']:.0f} % / {100 * frac['down']:.0f} % of joints on the hand")
    if not fits:
        raise InputError(where, f"joints do not match the depth under either y convention: {detail} "
                                f"(needs <= {Y_FIT_MAX_R:g} hand radii and >= {100 * Y_FIT_MIN_ON:.0f} %); "
                                f"wrong intrinsics or joints?")
    if len(fits) == 2:
        # A hand centred on row cy fits both ways by centroid; the mirrored hand's joints miss it.
        if abs(med["up"] - med["down"]) >= 0.1:
            fits = [min(fits, key=med.get)]
        elif abs(frac["up"] - frac["down"]) >= 0.05:
            fits = [max(fits, key=frac.get)]
        else:
            return YFit("ambiguous", dist["up"], dist["down"], len(e["up"]))
    return YFit(fits[0], dist["up"], dist["down"], len(e["up"]))


def _on_hand(depth_mm: np.ndarray, u: np.ndarray, v: np.ndarray) -> float:
    """Fraction of projected joints (pixels) that fall within 3 px of a valid depth pixel."""
    h, w = depth_mm.shape
    hits = 0
    for a, b in zip(np.rint(u).astype(int), np.rint(v).astype(int), strict=True):
        win = depth_mm[max(b - 3, 0):min(b + 4, h), max(a - 3, 0):min(a + 4, w)]
        hits += bool(win.size and (win > 0).any())
    return hits / len(u)


def sample_for_y_check(folders: list[GestureFolder], per_gesture: int = 5) -> tuple[list[np.ndarray], np.ndarray]:
    """Read a few evenly spaced frames of each gesture: (depth images mm, stored joints (K,21,3))."""
    depths, joints = [], []
    for gf in folders:
        idx = np.unique(np.linspace(0, len(gf.bins) - 1, min(per_gesture, len(gf.bins))).round().astype(int))
        for i in idx:
            depths.append(read_depth_bin(gf.bins[i]))
            joints.append(gf.joints_raw[i])
    return depths, np.stack(joints)


@dataclass(frozen=True)
class ImportResult:
    """What ``import_msra`` wrote: one shard path per subject and the y sign found per subject."""

    shards: tuple[Path, ...]
    y_conventions: tuple[tuple[str, YFit], ...]
    frames: int


def import_msra(root: str | os.PathLike, out_dir: str | os.PathLike, subjects: list[str] | None = None,
                force: bool = False, y_convention: str = "auto", progress: bool = True,
                log=print) -> ImportResult:
    """Convert an MSRA15-layout folder into pose shards ``OUT/<subject>.h5`` + ``manifest.json``.

    Everything is validated (joint.txt, every .bin header and size, the y convention) before the
    first shard is written; each shard is written to a temporary file and renamed. Existing
    shards are only replaced with ``force``.
    """
    from hpe_train.pose.shards import validate_shard, write_manifest

    root, out_dir = Path(root), Path(out_dir)
    subjects = _check_import_args(root, out_dir, subjects, force, y_convention)
    scanned: dict[str, list[GestureFolder]] = {}
    fits: dict[str, YFit] = {}
    for s in subjects:  # subject by subject: the first bad subject is the one reported
        scanned[s] = scan_subject(root, s)
        fits[s] = _subject_y_fit(root, s, scanned[s], y_convention)
    _check_gestures(root, subjects, scanned)
    conventions = sorted({f.convention for f in fits.values()})
    for c in conventions:
        log(f"y convention: {c}" + ("" if len(conventions) == 1 else
                                    f" ({', '.join(s for s, f in fits.items() if f.convention == c)})"))

    total = sum(len(g.bins) for fs in scanned.values() for g in fs)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  disable=not progress, transient=False) as bar:
        task = bar.add_task("import", total=total)
        for s in subjects:
            bar.update(task, description=f"import {s}")
            written.append(_write_subject(root, out_dir / f"{s}.h5", s, scanned[s], fits[s],
                                          lambda: bar.advance(task)))
    infos = [validate_shard(p) for p in sorted(out_dir.glob("*.h5"))]
    write_manifest(out_dir, infos, {"source": str(root.resolve())})
    return ImportResult(tuple(written), tuple(fits.items()), total)


def _check_import_args(root: Path, out_dir: Path, subjects: list[str] | None, force: bool,
                       y_convention: str) -> list[str]:
    """The subjects to import (default: all); raises before anything is read or written."""
    available = list_subjects(root)
    if subjects:
        for s in subjects:
            if s not in available:
                raise InputError(root / s, "subject folder missing")
    else:
        subjects = available
    if y_convention not in ("auto", "up", "down"):
        raise ConfigError(f"--y-convention must be auto, up or down, got {y_convention!r}")
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(out_dir, "exists and is not a directory")
    if not force:
        for s in subjects:
            if (out_dir / f"{s}.h5").exists():
                raise InputError(out_dir / f"{s}.h5", "already exists; pass --force to overwrite")
    return subjects


def _subject_y_fit(root: Path, s: str, folders: list[GestureFolder], y_convention: str) -> YFit:
    """The y sign of subject ``s``: detected, or ``y_convention`` where the data cannot tell."""
    depths, joints = sample_for_y_check(folders)
    fit = detect_y_convention(depths, joints, where=root / s)
    if fit.convention == "ambiguous":
        if y_convention == "auto":
            raise InputError(root / s, f"cannot tell the y convention: both fit ({fit.err_up_px:.1f} px up / "
                                       f"{fit.err_down_px:.1f} px down); pass --y-convention up|down")
        fit = YFit(y_convention, fit.err_up_px, fit.err_down_px, fit.frames)
    if y_convention != "auto" and fit.convention != y_convention:
        raise InputError(root / s, f"--y-convention {y_convention} contradicts the data, which fits "
                                   f"y {fit.convention} ({fit.err_up_px:.1f} px up / {fit.err_down_px:.1f} px down)")
    return fit


def _check_gestures(root: Path, subjects: list[str], scanned: dict[str, list[GestureFolder]]) -> None:
    # A subject lacking a gesture the others have is almost always an incomplete copy.
    sets = {s: {g.gesture for g in fs} for s, fs in scanned.items()}
    union = set().union(*sets.values())
    for s in subjects:
        missing = [g for g in GESTURES if g in union and g not in sets[s]]
        if missing:
            has = next(o for o in subjects if missing[0] in sets[o])
            raise InputError(root / s / missing[0], f"gesture folder missing (present for {has})")


def _write_subject(root: Path, dst: Path, s: str, folders: list[GestureFolder], fit: YFit, advance) -> Path:
    """Write subject ``s``'s shard atomically to ``dst`` (depth as uint16 mm, canonical joints, the
    CoM); ``advance()`` is called once per frame."""
    from glovelabel.atomic import atomic_path
    from glovelabel.camera import depth_to_uint16
    from hpe_train.pose.preprocess import CUBE_MM, center_of_mass
    from hpe_train.pose.shards import PoseShardWriter

    n = sum(len(g.bins) for g in folders)
    params = {"root": str(root.resolve()), "subject": s, "y_fit_up_px": fit.err_up_px,
              "y_fit_down_px": fit.err_down_px, "com_cube_mm": CUBE_MM}
    with atomic_path(dst, suffix=".h5.tmp") as tmp:
        with PoseShardWriter(tmp, n, intrinsics=MSRA_INTRINSICS, subject=s, gesture_names=GESTURES,
                             joint_names=JOINT_NAMES, y_convention_source=fit.convention,
                             source=f"MSRA15 {root.resolve() / s}", params=params) as w:
            i = 0
            for gf in folders:
                gid = GESTURES.index(gf.gesture)
                joints = canonical_joints(gf.joints_raw, fit.convention)
                for k, b in enumerate(gf.bins):
                    d = read_depth_bin(b)
                    com = center_of_mass(d, MSRA_INTRINSICS)
                    if com is None:  # an empty frame: fall back to the joints' centroid
                        com = joints[k].mean(0)
                    raw = depth_to_uint16(np.where(d > 0, d / 1000.0, np.nan).astype(np.float32))
                    w.write(i, raw, joints[k], com, gid, k)
                    i += 1
                    advance()
    return dst
