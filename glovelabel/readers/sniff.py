"""Which reader opens a path: the one place formats are told apart (DESIGN §3).

A folder holding ``metadata.yaml`` is a ROS 2 bag, any other folder a frame folder; a
``.bag`` (or a file starting ``#ROSBAG``) is a ROS 1 bag, a ``.db3`` / ``.mcap`` the ROS 2 bag
folder around it; a ``.r3d`` (or any zip) is Record3D; a container suffix (or none) is opened
with PyAV and is Azure Kinect when its tracks carry the K4A tags, Record3D RGBD mp4 when it has
one non-gray16 video stream and a trailing ``intrinsicMatrix``, else a generic colour + gray16
depth container. Bags are RealSense recordings (``glovelabel/readers/rosbag/``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from glovelabel.errors import ConfigError, RecordingError
from glovelabel.readers.av_util import GRAY16, open_av, pix_fmt, stream_tags
from glovelabel.readers.base import Recording

CONTAINER_SUFFIXES = (".mov", ".mp4", ".mkv", ".m4v", ".avi")
BAG_SUFFIXES = (".bag", ".db3", ".mcap")
_ZIP_MAGIC = b"PK\x03\x04"


def open_path(path: Path, *, min_confidence: int = 0, color_topic: str | None = None,
              depth_topic: str | None = None, **kw: Any) -> Recording:
    """The reader for ``path`` (an existing file or folder), opened with the reader keywords
    ``kw`` (intrinsics, depth_scale, intrinsics_file, registration); RecordingError if none fits.
    ``color_topic`` / ``depth_topic`` choose a bag's image topics (ConfigError for other formats)."""
    if _is_bag(path):
        from glovelabel.readers.rosbag.recording import BagRecording

        return BagRecording(path, color_topic=color_topic, depth_topic=depth_topic, **kw)
    if color_topic is not None or depth_topic is not None:
        raise ConfigError(f"{path}: --color-topic / --depth-topic apply to ROS bags only")
    if path.is_dir():
        from glovelabel.readers.folder import FolderRecording

        return FolderRecording(path, **kw)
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

        return R3DRecording(path, min_confidence=min_confidence, **kw)
    if suffix in CONTAINER_SUFFIXES or suffix == "":
        return open_container(path, **kw)
    raise RecordingError(path, f"unknown recording type {suffix!r} (expected a folder, .r3d, "
                         f"{', '.join(CONTAINER_SUFFIXES + BAG_SUFFIXES)})")


def _is_bag(path: Path) -> bool:
    """A ROS 2 bag folder, a ``.bag`` / ``.db3`` / ``.mcap`` file, or a file with the ROS 1 magic."""
    from glovelabel.readers.rosbag import ROS1_MAGIC, is_ros2_bag_dir

    if path.is_dir():
        return is_ros2_bag_dir(path)
    if path.suffix.lower() in BAG_SUFFIXES:
        return True
    try:
        with open(path, "rb") as f:
            return f.read(len(ROS1_MAGIC)) == ROS1_MAGIC
    except OSError:
        return False


def open_container(path: Path, *, intrinsics=None, depth_scale: float | None = None,
                   intrinsics_file: Path | None = None, registration: str = "auto", **kwargs: Any) -> Recording:
    """Open a .mov/.mp4/.mkv: Azure Kinect, Record3D RGBD mp4 or a generic colour+depth container."""
    from glovelabel.readers.container import GenericContainerRecording, pick_streams
    from glovelabel.readers.kinect import KinectRecording
    from glovelabel.readers.rgbd_mp4 import RGBDMp4Recording, find_intrinsic_matrix

    container = open_av(path)
    try:
        video = [s for s in container.streams if s.type == "video"]
        if not video:
            raise RecordingError(path, "no video streams: not an RGBD recording")
        if is_kinect(container):
            return KinectRecording(path, container, registration=registration, intrinsics_file=intrinsics_file,
                                   **kwargs)
        if len(video) == 1 and pix_fmt(video[0]) not in GRAY16 and find_intrinsic_matrix(path) is not None:
            return RGBDMp4Recording(path, container, registration=registration, **kwargs)
        color_i, depth_i = pick_streams(path, video)
        return GenericContainerRecording(path, container, color_i, depth_i, intrinsics=intrinsics,
                                         intrinsics_file=intrinsics_file, depth_scale=depth_scale,
                                         registration=registration)
    finally:
        container.close()


def is_kinect(container) -> bool:
    """Whether an open PyAV container is an Azure Kinect ``k4arecorder`` file (calibration
    attachment, or COLOR + DEPTH tracks with K4A tags)."""
    tags = [stream_tags(s) for s in container.streams]
    has_cal = any("k4a_calibration_file" in t for t in tags)
    titled = {t.get("title", "").upper() for t in tags}
    return has_cal or ({"COLOR", "DEPTH"} <= titled and any(k.startswith("k4a_") for t in tags for k in t))
