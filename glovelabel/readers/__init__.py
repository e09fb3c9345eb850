"""RGBD recording readers: one iterator API over every supported format (DESIGN §3).

    from glovelabel.readers import open_recording
    with open_recording("take1.mkv") as rec:
        for frame in rec.frames(every=2):
            frame.color   # uint8 HxWx3 RGB
            frame.depth   # float32 HxW metres, NaN invalid, registered to frame.color

Consumers with threads of their own pass ``ReadOptions`` to ``frames()`` (raw payloads
instead of RGB / metres, deferred conversion: see ``glovelabel.readers.base.ReadOptions``).

Formats: generic colour + gray16 depth containers (.mov/.mp4/.mkv), Azure Kinect .mkv
(depth reprojected into the colour camera), Intel RealSense ROS bags (RealSense Viewer
``.bag``, realsense-ros ROS 1 / ROS 2 bags), Record3D .r3d and RGBD .mp4, frame folders
(colour + 16-bit depth PNGs, TUM RGB-D lists). See docs/formats/readers.md.
"""

from __future__ import annotations

import os
from pathlib import Path

from glovelabel.camera import Intrinsics
from glovelabel.errors import RecordingError
from glovelabel.readers.base import (
    REGISTRATIONS,
    DecodeStats,
    Frame,
    PendingFrame,
    ReadOptions,
    Recording,
    decode_only,
)
from glovelabel.readers.sniff import CONTAINER_SUFFIXES, open_path

__all__ = ["Frame", "PendingFrame", "ReadOptions", "Recording", "DecodeStats", "open_recording", "decode_only",
           "REGISTRATIONS", "CONTAINER_SUFFIXES"]


def open_recording(path: str | os.PathLike, *, intrinsics: Intrinsics | str | None = None,
                   depth_scale: float | None = None, intrinsics_file: str | os.PathLike | None = None,
                   registration: str = "auto", scale: float = 1.0, prefetch: int | None = None,
                   min_confidence: int = 0, color_topic: str | None = None,
                   depth_topic: str | None = None) -> Recording:
    """Open an RGBD recording of any supported format; raises RecordingError if it cannot.

    ``intrinsics``: "fx,fy,cx,cy" (pixels at colour resolution) or an Intrinsics, used only
    when neither the recording nor a sidecar ``<stem>.intrinsics.json`` (or
    ``intrinsics_file``) has them. ``depth_scale``: raw depth units per metre (1000 = mm)
    for formats whose metadata does not say. ``registration``: ``auto`` (format default),
    ``color`` (common grid = colour camera), ``depth`` (colour resampled to the depth
    grid; .r3d, folders, containers with smaller aligned depth), ``color-raw`` (Kinect:
    keep the distorted colour image). ``scale`` in (0, 1]: shrink the common grid.
    ``prefetch``: frames decoded ahead in a background thread by reads that do not say
    (``ReadOptions.prefetch``; default 4; 0 = none).
    ``min_confidence``: Record3D .r3d only: depth below this confidence (0..2) becomes invalid.
    ``color_topic`` / ``depth_topic``: ROS bags only: the image topics to read (default: the
    RealSense layout's).
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "no such file or folder")
    if registration not in REGISTRATIONS:
        raise RecordingError(path, f"unknown registration {registration!r} (choose from {', '.join(REGISTRATIONS)})")
    if prefetch is not None and prefetch < 0:
        raise RecordingError(path, f"prefetch must be >= 0, got {prefetch}")
    ifile = Path(intrinsics_file) if intrinsics_file is not None else None
    rec = open_path(path, intrinsics=intrinsics, depth_scale=depth_scale, intrinsics_file=ifile,
                    registration=registration, min_confidence=min_confidence, color_topic=color_topic,
                    depth_topic=depth_topic)
    if scale != 1.0:
        rec.set_scale(scale)
    if prefetch is not None:
        rec.default_prefetch = int(prefetch)
    return rec
