"""RGBD recording readers: one iterator API over every supported format (DESIGN §3).

    from glovelabel.readers import open_recording
    with open_recording("take1.mkv") as rec:
        for frame in rec.frames(every=2):
            frame.color   # uint8 HxWx3 RGB
            frame.depth   # float32 HxW metres, NaN invalid, registered to frame.color

Formats: generic colour + gray16 depth containers (.mov/.mp4/.mkv), Azure Kinect .mkv
(depth reprojected into the colour camera), Record3D .r3d and RGBD .mp4, frame folders
(colour + 16-bit depth PNGs, TUM RGB-D lists). See docs/formats/readers.md.
"""

from __future__ import annotations

import os
from pathlib import Path

from glovelabel.camera import Intrinsics
from glovelabel.errors import RecordingError
from glovelabel.readers.base import REGISTRATIONS, DecodeStats, Frame, Recording, decode_only

__all__ = ["Frame", "Recording", "DecodeStats", "open_recording", "decode_only", "REGISTRATIONS",
           "CONTAINER_SUFFIXES"]

CONTAINER_SUFFIXES = (".mov", ".mp4", ".mkv", ".m4v", ".avi")
_ZIP_MAGIC = b"PK\x03\x04"


def open_recording(path: str | os.PathLike, *, intrinsics: Intrinsics | str | None = None,
                   depth_scale: float | None = None, intrinsics_file: str | os.PathLike | None = None,
                   registration: str = "auto", scale: float = 1.0, prefetch: int | None = None,
                   min_confidence: int = 0) -> Recording:
    """Open an RGBD recording of any supported format; raises RecordingError if it cannot.

    ``intrinsics``: "fx,fy,cx,cy" (pixels at colour resolution) or an Intrinsics, used only
    when neither the recording nor a sidecar ``<stem>.intrinsics.json`` (or
    ``intrinsics_file``) has them. ``depth_scale``: raw depth units per metre (1000 = mm)
    for formats whose metadata does not say. ``registration``: ``auto`` (format default),
    ``color`` (common grid = colour camera), ``depth`` (colour resampled to the depth
    grid; .r3d, folders, containers with smaller aligned depth), ``color-raw`` (Kinect:
    keep the distorted colour image). ``scale`` in (0, 1]: shrink the common grid.
    ``prefetch``: frames decoded ahead in a background thread (default 4; 0 = none).
    ``min_confidence``: Record3D .r3d only: depth below this confidence (0..2) becomes invalid.
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "no such file or folder")
    if registration not in REGISTRATIONS:
        raise RecordingError(path, f"unknown registration {registration!r} (choose from {', '.join(REGISTRATIONS)})")
    ifile = Path(intrinsics_file) if intrinsics_file is not None else None
    kw = dict(intrinsics=intrinsics, depth_scale=depth_scale, intrinsics_file=ifile, registration=registration)
    if path.is_dir():
        from glovelabel.readers.folder import FolderRecording

        rec: Recording = FolderRecording(path, **kw)
    else:
        try:
            size = path.stat().st_size
            with open(path, "rb") as f:
                head = f.read(8)
        except OSError as e:
            raise RecordingError(path, f"cannot read ({e.strerror})") from None
        if size == 0:
            raise RecordingError(path, "empty file")
        suffix = path.suffix.lower()
        if suffix == ".r3d" or head.startswith(_ZIP_MAGIC):
            from glovelabel.readers.r3d import R3DRecording

            rec = R3DRecording(path, min_confidence=min_confidence, **kw)
        elif suffix in CONTAINER_SUFFIXES or suffix == "":
            from glovelabel.readers.container import open_container

            rec = open_container(path, **kw)
        else:
            raise RecordingError(path, f"unknown recording type {suffix!r} (expected a folder, .r3d, "
                                 f"{', '.join(CONTAINER_SUFFIXES)})")
    if scale != 1.0:
        rec.set_scale(scale)
    if prefetch is not None:
        if prefetch < 0:
            raise RecordingError(path, f"prefetch must be >= 0, got {prefetch}")
        rec.prefetch = int(prefetch)
    return rec
