"""Which topics of a bag hold the colour and depth streams, and where their calibration is.

Two layouts are recognised (docs/formats/readers.md, RealSense):
- **librealsense** (RealSense Viewer, ``rs-record``, ``rs2::recorder``; a ROS 1 bag):
  ``/device_D/sensor_S/<Stream>_N/image/data`` images, ``.../info/camera_info`` intrinsics,
  ``.../info`` stream info (fps), ``.../tf/<ref>`` extrinsics from the reference stream of
  group ``ref`` to this stream, the depth unit as the sensor's ``Depth Units`` option
  (``/device_D/sensor_S/option/Depth Units/value``, file version 3+) or property (version 2).
- **realsense-ros** (``ros2 bag record`` / ``rosbag record`` of the wrapper's topics):
  ``<ns>/color/image_raw``, ``<ns>/depth/image_rect_raw`` or ``<ns>/aligned_depth_to_color/image_raw``
  (raw, or ``/compressed`` / ``/compressedDepth``), a ``camera_info`` beside each, and
  ``<ns>/extrinsics/depth_to_color``.
Topics chosen by hand (``color_topic`` / ``depth_topic``) take their ``camera_info`` from beside
them (``.../image_raw`` -> ``.../camera_info``; ``.../image/data`` -> ``.../info/camera_info``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from glovelabel.errors import RecordingError
from glovelabel.readers.rosbag.images import IMAGE_TYPES

_RS_IMAGE = re.compile(r"^(/device_\d+/sensor_\d+)/(Color|Depth)_\d+/image/data$")
_ROS_COLOR = re.compile(r"^(.*)/color/image_(raw|rect_color)(/compressed)?$")
_ROS_DEPTH = re.compile(r"^(.*)/(aligned_depth_to_color/image_raw|depth/image_rect_raw|depth/image_raw)"
                        r"(/compressedDepth)?$")


@dataclass(frozen=True)
class Layout:
    """The chosen streams: ``kind`` (librealsense, realsense-ros, chosen), image topics and the
    ``camera_info`` topics beside them (None where the bag has none), whether the depth is
    already on the colour grid by its topic name, and the extrinsics topic (realsense-ros)."""

    kind: str
    color_topic: str
    depth_topic: str
    color_info: str | None
    depth_info: str | None
    aligned_by_name: bool
    extrinsics_topic: str | None = None


def image_topics(topics: dict[str, tuple[str, int]]) -> list[str]:
    """The topics holding image messages, sorted."""
    return sorted(t for t, (typ, _) in topics.items() if typ in IMAGE_TYPES)


def _listing(topics: dict[str, tuple[str, int]]) -> str:
    shown = [f"{t} ({topics[t][1]} msgs)" for t in image_topics(topics)]
    return ", ".join(shown) if shown else "none"


def info_topic_beside(topic: str) -> str:
    """The ``camera_info`` topic that belongs with image topic ``topic``."""
    if topic.endswith("/image/data"):
        return topic[: -len("/image/data")] + "/info/camera_info"
    base = re.sub(r"/(compressed|compressedDepth|theora)$", "", topic)
    return base.rpartition("/")[0] + "/camera_info"


def find_layout(path: Path, topics: dict[str, tuple[str, int]], color_topic: str | None = None,
                depth_topic: str | None = None) -> Layout:
    """The layout of a bag whose topics are ``topics`` (name -> (message type, count)); the
    chosen topics win. RecordingError (listing the image topics) when nothing fits."""
    imgs = image_topics(topics)
    for name, t in (("--color-topic", color_topic), ("--depth-topic", depth_topic)):
        if t is not None and t not in imgs:
            raise RecordingError(path, f"{name} {t} is not an image topic of this bag (image topics: "
                                 f"{_listing(topics)})")
    found = _librealsense(imgs) or _realsense_ros(path, imgs, topics)
    if found is None and (color_topic is None or depth_topic is None):
        what = "no depth image topic" if any("color" in t.lower() for t in imgs) and not any(
            "depth" in t.lower() for t in imgs) else "no RealSense colour + depth topics recognised"
        raise RecordingError(path, f"{what} (image topics: {_listing(topics)}); choose the streams with "
                             "--color-topic and --depth-topic")
    ctopic = color_topic or found.color_topic
    dtopic = depth_topic or found.depth_topic
    if found is not None and (ctopic, dtopic) == (found.color_topic, found.depth_topic):
        return found
    kind = "librealsense" if _RS_IMAGE.match(ctopic) and _RS_IMAGE.match(dtopic) else "chosen"
    infos = {t: info_topic_beside(t) for t in (ctopic, dtopic)}
    ext = next((t for t in sorted(topics) if t.endswith("extrinsics/depth_to_color")), None)
    return Layout(kind, ctopic, dtopic, infos[ctopic] if infos[ctopic] in topics else None,
                  infos[dtopic] if infos[dtopic] in topics else None,
                  "aligned_depth_to_color" in dtopic, None if kind == "librealsense" else ext)


def _librealsense(imgs: list[str]) -> Layout | None:
    color = [t for t in imgs if (m := _RS_IMAGE.match(t)) and m.group(2) == "Color"]
    depth = [t for t in imgs if (m := _RS_IMAGE.match(t)) and m.group(2) == "Depth"]
    if not color or not depth:
        return None
    c, d = color[0], depth[0]  # stream index 0 of the first device (sorted names)
    return Layout("librealsense", c, d, info_topic_beside(c), info_topic_beside(d), False)


def _realsense_ros(path: Path, imgs: list[str], topics: dict[str, tuple[str, int]]) -> Layout | None:
    colors: dict[str, list[str]] = {}
    depths: dict[str, list[str]] = {}
    for t in imgs:
        if m := _ROS_COLOR.match(t):
            colors.setdefault(m.group(1), []).append(t)
        elif m := _ROS_DEPTH.match(t):
            depths.setdefault(m.group(1), []).append(t)
    spaces = sorted(set(colors) & set(depths))
    if not spaces:
        return None
    if len(spaces) > 1:
        raise RecordingError(path, f"several cameras recorded ({', '.join(s or '/' for s in spaces)}; image "
                             f"topics: {_listing(topics)}); choose one with --color-topic and --depth-topic")
    ns = spaces[0]

    def rank(t: str) -> tuple:  # aligned depth first (no registration needed), raw before compressed
        return ("aligned_depth_to_color" not in t, t.endswith(("/compressed", "/compressedDepth")), t)

    c, d = min(colors[ns], key=rank), min(depths[ns], key=rank)
    ci, di = info_topic_beside(c), info_topic_beside(d)
    ext = f"{ns}/extrinsics/depth_to_color"
    return Layout("realsense-ros", c, d, ci if ci in topics else None, di if di in topics else None,
                  "aligned_depth_to_color" in d, ext if ext in topics else None)
