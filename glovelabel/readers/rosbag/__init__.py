"""RealSense recordings in ROS bags (ROS 1 ``.bag``, ROS 2 sqlite3 / mcap folders), read with
``rosbags`` (pure Python, no SDK): ``bag`` opens and streams, ``layout`` finds the topics,
``images`` turns image messages into arrays, ``calibration`` reads intrinsics / extrinsics /
the depth unit, ``pairing`` pairs colour and depth by time, ``recording`` is the reader."""

from __future__ import annotations

from pathlib import Path

ROS1_MAGIC = b"#ROSBAG V"


def is_ros2_bag_dir(path: Path) -> bool:
    """Whether ``path`` is a ROS 2 bag folder (it holds ``metadata.yaml``)."""
    return path.is_dir() and (path / "metadata.yaml").is_file()
