"""Pose shards: one HDF5 file per subject holding full depth frames and 3D joints.

Layout (schema ``hpe_train.pose_shard``, version 1; documented in docs/formats/pose-shard.md):

``/depth``      (N, H, W) uint16, attr ``depth_unit_m`` (0.001 = mm), 0 = invalid; one frame per
                chunk, gzip level 1, so reading one frame never reads the whole shard.
``/joints``     (N, 21, 3) float32 mm, camera space x right, y down, z forward.
``/com``        (N, 3) float32 mm: centre of mass of the frame's valid depth (see preprocess).
``/gesture``    (N,) uint8 index into attr ``gesture_names``.
``/subject``    (N,) uint8 index into attr ``subject_names`` (one name per shard today).
``/frame``      (N,) uint32 frame number inside its gesture folder.
File attrs: ``schema``, ``schema_version``, ``tool_version``, ``intrinsics`` (JSON), ``subject``,
``y_convention_source`` / ``y_convention`` ("down" = stored), ``joint_names``, ``source``,
``params`` (JSON) and ``complete`` (written last, True only after every frame is in).
The file is written under a temporary name and renamed, so a killed import leaves no shard.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from glovelabel import __version__
from glovelabel.camera import Intrinsics
from glovelabel.errors import ShardError

SCHEMA = "hpe_train.pose_shard"
SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
MANIFEST_SCHEMA = "hpe_train.pose_manifest"


@dataclass(frozen=True)
class ShardInfo:
    """Summary of one pose shard (from the manifest or the file's attributes)."""

    path: Path
    subject: str
    frames: int
    gestures: tuple[str, ...]
    y_convention_source: str


class PoseShardWriter:
    """Write one shard of a known frame count; use as a context manager around ``atomic_path``.

    ``with atomic_path(p) as tmp, PoseShardWriter(tmp, n, ...) as w: w.write(i, depth, joints, ...)``.
    """

    def __init__(self, path: str | os.PathLike, n_frames: int, *, intrinsics: Intrinsics, subject: str,
                 gesture_names: tuple[str, ...], joint_names: tuple[str, ...], y_convention_source: str,
                 source: str = "", params: dict | None = None, depth_unit_m: float = 0.001):
        import h5py

        self.n = int(n_frames)
        self.f = h5py.File(path, "w")
        h, w = intrinsics.height, intrinsics.width
        self.depth = self.f.create_dataset("depth", (self.n, h, w), np.uint16, chunks=(1, h, w),
                                           compression="gzip", compression_opts=1)
        self.depth.attrs["depth_unit_m"] = depth_unit_m
        self.joints = self.f.create_dataset("joints", (self.n, len(joint_names), 3), np.float32)
        self.com = self.f.create_dataset("com", (self.n, 3), np.float32)
        self.gesture = self.f.create_dataset("gesture", (self.n,), np.uint8)
        self.subject = self.f.create_dataset("subject", (self.n,), np.uint8)
        self.frame = self.f.create_dataset("frame", (self.n,), np.uint32)
        a = self.f.attrs
        a["schema"] = SCHEMA
        a["schema_version"] = SCHEMA_VERSION
        a["tool_version"] = __version__
        a["intrinsics"] = intrinsics.to_json()
        a["subject"] = subject
        a["subject_names"] = json.dumps([subject])
        a["gesture_names"] = json.dumps(list(gesture_names))
        a["joint_names"] = json.dumps(list(joint_names))
        a["joints_frame"] = "camera mm: x right, y down (image rows), z forward"
        a["y_convention"] = "down"
        a["y_convention_source"] = y_convention_source
        a["source"] = source
        a["params"] = json.dumps(params or {})
        a["complete"] = False
        self.written = 0

    def write(self, i: int, depth_uint16: np.ndarray, joints_mm: np.ndarray, com_mm: np.ndarray,
              gesture: int, frame: int, subject: int = 0) -> None:
        """Store frame ``i``: depth (H, W) uint16 in depth units, joints (21, 3) mm, CoM (3,) mm."""
        self.depth[i] = depth_uint16
        self.joints[i] = joints_mm
        self.com[i] = com_mm
        self.gesture[i] = gesture
        self.frame[i] = frame
        self.subject[i] = subject
        self.written += 1

    def close(self, complete: bool) -> None:
        """Set the ``complete`` flag (only if every frame was written) and close the file."""
        if complete and self.written != self.n:
            raise ShardError(self.f.filename, f"only {self.written} of {self.n} frames written")
        self.f.attrs["complete"] = bool(complete)
        self.f.close()

    def __enter__(self) -> "PoseShardWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(complete=exc_type is None)


class PoseShard:
    """Read access to one pose shard. Opens the file lazily (safe across DataLoader forks)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with self._open() as f:
            a = f.attrs
            self.subject = str(a["subject"])
            self.intrinsics = Intrinsics.from_dict(json.loads(a["intrinsics"]))
            self.gesture_names = tuple(json.loads(a["gesture_names"]))
            self.joint_names = tuple(json.loads(a["joint_names"]))
            self.y_convention_source = str(a["y_convention_source"])
            self.tool_version = str(a["tool_version"])
            self.params = json.loads(a["params"])
            self.depth_unit_m = float(f["depth"].attrs["depth_unit_m"])
            self.n = int(f["depth"].shape[0])
            # Small per-frame arrays are read once; depth frames stay on disk.
            self.joints = f["joints"][()]
            self.com = f["com"][()]
            self.gesture = f["gesture"][()]
            self.frame = f["frame"][()]
        self._f = self._depth = self._pid = None

    def _open(self):
        import h5py

        try:
            f = h5py.File(self.path, "r")
        except (OSError, ValueError) as e:
            raise ShardError(self.path, f"cannot open as HDF5: {e}") from None
        a = f.attrs
        if a.get("schema") != SCHEMA:
            f.close()
            raise ShardError(self.path, f"not a pose shard (schema {a.get('schema')!r}, expected {SCHEMA!r})")
        if int(a.get("schema_version", -1)) != SCHEMA_VERSION:
            f.close()
            raise ShardError(self.path, f"schema_version {a.get('schema_version')} is not supported "
                                        f"(this tool reads {SCHEMA_VERSION})")
        if not bool(a.get("complete", False)):
            f.close()
            raise ShardError(self.path, "incomplete shard (the writer did not finish); re-import it")
        return f

    def __len__(self) -> int:
        return self.n

    def depth_raw(self, i: int) -> np.ndarray:
        """Frame ``i`` as stored: (H, W) uint16 in units of ``depth_unit_m``, 0 = invalid."""
        # h5py handles must not cross a fork: reopen in each DataLoader worker.
        if self._f is None or self._pid != os.getpid():
            self._f = self._open()
            self._depth = self._f["depth"]
            self._pid = os.getpid()
        return self._depth[i]

    def depth_mm(self, i: int) -> np.ndarray:
        """Frame ``i`` as (H, W) float32 millimetres, 0 = invalid."""
        return self.depth_raw(i).astype(np.float32) * np.float32(self.depth_unit_m * 1000.0)

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_f"] = d["_depth"] = d["_pid"] = None
        return d

    def close(self) -> None:
        """Close this process's file handle (reopened on the next read)."""
        if self._f is not None:
            self._f.close()
            self._f = self._depth = None


def validate_shard(path: str | os.PathLike) -> ShardInfo:
    """Open a shard and check its schema, completeness and dataset shapes; return its summary."""
    s = PoseShard(path)
    import h5py

    with h5py.File(path, "r") as f:
        n = s.n
        for name, shape in (("joints", (n, len(s.joint_names), 3)), ("com", (n, 3)), ("gesture", (n,)),
                            ("frame", (n,)), ("subject", (n,))):
            if name not in f or f[name].shape != shape:
                raise ShardError(path, f"dataset /{name} missing or not of shape {shape}")
        if f["depth"].shape[1:] != (s.intrinsics.height, s.intrinsics.width):
            raise ShardError(path, "depth frames do not match the intrinsics' image size")
    if not np.isfinite(s.joints).all():
        raise ShardError(path, "non-finite joints")
    if s.gesture.size and int(s.gesture.max()) >= len(s.gesture_names):
        raise ShardError(path, "gesture id out of range of gesture_names")
    return ShardInfo(Path(path), s.subject, n, tuple(s.gesture_names[g] for g in np.unique(s.gesture)),
                     s.y_convention_source)


def write_manifest(out_dir: str | os.PathLike, infos: list[ShardInfo], params: dict) -> Path:
    """Write ``manifest.json`` listing every shard of a pose dataset (subject ids for leave-one-out)."""
    from glovelabel.atomic import write_json

    out_dir = Path(out_dir)
    p = out_dir / MANIFEST
    write_json(p, {
        "schema": MANIFEST_SCHEMA, "schema_version": 1, "tool_version": __version__, "params": params,
        "shards": [{"path": i.path.name, "subject": i.subject, "frames": i.frames,
                    "gestures": list(i.gestures), "y_convention_source": i.y_convention_source}
                   for i in infos],
    })
    return p


def open_dataset_dir(data_dir: str | os.PathLike) -> dict[str, PoseShard]:
    """All shards of a pose dataset folder by subject, from its manifest (or ``*.h5`` if none)."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise ShardError(data_dir, "not a directory of pose shards (run `hpe-train import-msra` first)")
    mp = data_dir / MANIFEST
    if mp.is_file():
        try:
            m = json.loads(mp.read_text())
            paths = [data_dir / s["path"] for s in m["shards"]]
        except (ValueError, KeyError, TypeError) as e:
            raise ShardError(mp, f"malformed manifest: {e}") from None
    else:
        paths = sorted(data_dir.glob("*.h5"))
    if not paths:
        raise ShardError(data_dir, "no pose shards (*.h5) found")
    out: dict[str, PoseShard] = {}
    for p in paths:
        if not p.is_file():
            raise ShardError(p, "listed in the manifest but missing")
        s = PoseShard(p)
        if s.subject in out:
            raise ShardError(p, f"subject {s.subject} appears in two shards")
        out[s.subject] = s
    return dict(sorted(out.items(), key=lambda kv: (len(kv[0]), kv[0])))
