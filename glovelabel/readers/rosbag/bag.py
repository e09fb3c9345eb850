"""Opening a ROS 1 ``.bag`` or a ROS 2 bag folder (sqlite3 or mcap) with ``rosbags``, streaming.

Only the bag's index is read up front; messages are read one chunk at a time as they are
iterated, so a bag of any size costs a few frames of memory. Every failure of the bag itself
(not a bag, truncated, unindexed, damaged chunk, undeserialisable message) is a
:class:`~glovelabel.errors.RecordingError` naming the file.
"""

from __future__ import annotations

import sqlite3
import struct
from bisect import bisect_left
from pathlib import Path
from typing import Any, Iterable, Iterator

from glovelabel.errors import RecordingError

#: realsense-ros' extrinsics message, for ROS 2 bags that store no message definitions (Humble sqlite3).
_RS2_EXTRINSICS = "float64[9] rotation\nfloat64[3] translation\n"
ROS2_SUFFIXES = (".db3", ".mcap")


def bag_root(path: Path) -> Path:
    """What ``rosbags`` opens for ``path``: the ``.bag`` file, or the ROS 2 bag folder (a
    ``.db3`` / ``.mcap`` file stands for the folder holding it and its ``metadata.yaml``)."""
    if path.is_file() and path.suffix.lower() in ROS2_SUFFIXES:
        if not (path.parent / "metadata.yaml").is_file():
            raise RecordingError(path, "ROS 2 bag file without its metadata.yaml beside it: open the bag folder "
                                 "that `ros2 bag record` wrote")
        return path.parent
    return path


def _typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.LATEST)
    ts.register(get_types_from_msg(_RS2_EXTRINSICS, "realsense2_camera_msgs/msg/Extrinsics"))
    return ts


def _errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError

    return (AnyReaderError, Reader1Error, Reader2Error, SerdeError, sqlite3.DatabaseError, struct.error,
            EOFError, OSError, KeyError, ValueError, AssertionError, IndexError)


def bag_error(path: Path, err: BaseException) -> RecordingError:
    """The one-line error for a failure of the bag itself."""
    text = " ".join(str(a) for a in err.args) or type(err).__name__
    if "not indexed" in text:
        return RecordingError(path, "ROS bag is not indexed: truncated, or the recorder did not finish "
                              "(`rosbag reindex` can repair it)")
    return RecordingError(path, f"cannot read the bag: truncated or damaged? ({text})")


class Bag:
    """An open bag (context manager): topics, a few small messages, and streamed image messages."""

    def __init__(self, path: Path):
        self.path = path
        self.root = bag_root(path)
        self.is2 = self.root.is_dir()
        self._errors = _errors()
        self.reader: Any = None

    def __enter__(self) -> "Bag":
        from rosbags.highlevel import AnyReader

        if not self.is2 and self.root.suffix.lower() != ".bag":
            raise RecordingError(self.path, "a ROS 1 bag must be named *.bag")
        try:
            self.reader = AnyReader([self.root], default_typestore=_typestore())
            self.reader.open()
        except self._errors as e:
            raise bag_error(self.path, e) from None
        return self

    def __exit__(self, *exc) -> None:
        if self.reader is not None and self.reader.stack is not None:
            self.reader.close()

    @property
    def topics(self) -> dict[str, tuple[str, int]]:
        """Topic -> (message type, message count)."""
        out: dict[str, tuple[str, int]] = {}
        for c in self.reader.connections:
            typ, n = out.get(c.topic, (c.msgtype, 0))
            out[c.topic] = (typ, n + c.msgcount)
        return out

    def _connections(self, topics: Iterable[str]) -> list:
        want = set(topics)
        return [c for c in self.reader.connections if c.topic in want]

    def raw_messages(self, topics: Iterable[str], start_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time ns, serialised message) of ``topics`` in log-time order."""
        conns = self._connections(topics)
        if not conns:
            return
        try:
            for conn, t, raw in self.reader.messages(connections=conns, start=start_ns):
                yield conn.topic, t, raw
        except self._errors as e:
            raise bag_error(self.path, e) from None

    def deserialize(self, raw: bytes, msgtype: str):
        """The message object of one serialised message."""
        try:
            return self.reader.deserialize(raw, msgtype)
        except self._errors as e:
            raise bag_error(self.path, e) from None

    def messages(self, topic: str, limit: int | None = None) -> list:
        """Up to ``limit`` deserialised messages of a (small) topic, in order."""
        typ = self.topics.get(topic, ("", 0))[0]
        out = []
        for _, _, raw in self.raw_messages([topic]):
            out.append(self.deserialize(raw, typ))
            if limit is not None and len(out) >= limit:
                break
        return out

    def first(self, topic: str | None):
        """The first message of ``topic`` (None if the topic is absent or empty)."""
        if topic is None or topic not in self.topics:
            return None
        got = self.messages(topic, limit=1)
        return got[0] if got else None

    def log_times(self, topic: str) -> list[int] | None:
        """Sorted log times (ns) of every message of ``topic`` from the ROS 1 index, without
        reading messages; None for ROS 2 bags (their index is not at hand)."""
        if self.is2:
            return None
        times: list[int] = []
        for c in self._connections([topic]):
            idx = getattr(c.owner, "indexes", {}).get(c.id)
            if idx is None:
                return None
            times.extend(e.time for e in idx)
        return sorted(times)


def header_stamp(raw: bytes, is2: bool) -> float:
    """``header.stamp`` in seconds of a serialised message that starts with a std_msgs/Header
    (Image, CompressedImage), read without deserialising the rest."""
    if is2:  # CDR: 4-byte encapsulation header, then int32 sec, uint32 nanosec
        order = "<" if raw[1] & 1 else ">"
        sec, nsec = struct.unpack_from(order + "iI", raw, 4)
    else:  # ROS 1: uint32 seq, then uint32 sec, uint32 nsec
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return sec + nsec * 1e-9


def seek_index(times: list[int], start: int, margin_ns: int) -> tuple[int, int]:
    """(log time to start reading at, ordinal of the first colour message read from there) so
    that colour message ``start`` and its depth partner are read; ``times`` from :meth:`Bag.log_times`."""
    t = times[start] - margin_ns
    return t, bisect_left(times, t)
