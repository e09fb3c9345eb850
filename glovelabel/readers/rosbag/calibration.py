"""Intrinsics, lens models, extrinsics and the depth unit, from the messages a bag recorded.

- ``sensor_msgs/CameraInfo``: K = (fx, 0, cx, 0, fy, cy, 0, 0, 1) pixels (OpenCV's centre-of-pixel
  origin), D and ``distortion_model``: ROS ``plumb_bob`` (k1, k2, p1, p2, k3) and
  ``rational_polynomial`` (k1..k6 order as OpenCV), librealsense ``Brown Conrady`` (= plumb_bob),
  ``Modified Brown Conrady`` / ``Inverse Brown Conrady`` (lens model ``rs-modified`` of
  ``glovelabel/readers/registration.py``), ``None``. Other models are refused unless every
  coefficient is zero.
- librealsense ``tf/<ref>`` (``geometry_msgs/Transform``): the extrinsics from the reference
  stream of group ``ref`` to the stream (X_stream = R X_ref + t, metres; the quaternion is
  the usual one), so depth -> colour = T_colour * inverse(T_depth).
- realsense-ros ``extrinsics/depth_to_color``: ``rotation`` is librealsense's column-major 3x3,
  ``translation`` metres: X_colour = R X_depth + t.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from glovelabel.errors import RecordingError
from glovelabel.readers.registration import CameraModel

#: Normalised radius beyond which a projection is invalid: RealSense lenses stay far inside it.
METRIC_RADIUS = 4.0
_OPENCV = {"plumb_bob", "brown conrady", "brown_conrady", "rational_polynomial", "none", ""}
_RS_MODIFIED = {"modified brown conrady", "inverse brown conrady"}


def _field(msg, name: str):
    """A CameraInfo field: ROS 1 spells them ``K``, ``D``; ROS 2 ``k``, ``d``."""
    v = getattr(msg, name, None)
    return getattr(msg, name.lower()) if v is None else v


def camera_from_info(path: Path, topic: str, msg, R: np.ndarray | None = None,
                     t: np.ndarray | None = None) -> CameraModel:
    """The camera a ``CameraInfo`` message describes, with R, t from depth camera to it."""
    K = np.asarray(_field(msg, "K"), dtype=np.float64).reshape(-1)
    D = np.asarray(_field(msg, "D"), dtype=np.float64).reshape(-1)
    w, h = int(msg.width), int(msg.height)
    if K.size != 9 or K[0] <= 0 or K[4] <= 0 or w <= 0 or h <= 0:
        raise RecordingError(path, f"{topic}: camera_info has no usable intrinsics (K={K.tolist()}, {w}x{h})")
    name = str(msg.distortion_model).strip().lower()
    dist = np.zeros(8)
    if name in _OPENCV or name in _RS_MODIFIED:
        n = min(D.size, 8 if name == "rational_polynomial" else 5)
        dist[:n] = D[:n]
    elif np.any(D):
        raise RecordingError(path, f"{topic}: unsupported lens model {msg.distortion_model!r} with non-zero "
                             "coefficients (supported: plumb_bob, rational_polynomial, Brown Conrady, Modified/"
                             "Inverse Brown Conrady)")
    model = "rs-modified" if name in _RS_MODIFIED else "opencv"
    Km = np.array([[K[0], K[1], K[2]], [K[3], K[4], K[5]], [0.0, 0.0, 1.0]])
    return CameraModel(Km, dist, w, h, METRIC_RADIUS, np.eye(3) if R is None else R,
                       np.zeros(3) if t is None else t, model=model)


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w); normalised first."""
    q = np.array([x, y, z, w], dtype=np.float64)
    n = np.linalg.norm(q)
    if n < 1e-9:
        raise ValueError("zero quaternion")
    x, y, z, w = q / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def transform_rt(msg) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of a ``geometry_msgs/Transform``."""
    q, tr = msg.rotation, msg.translation
    return quaternion_matrix(q.x, q.y, q.z, q.w), np.array([tr.x, tr.y, tr.z], dtype=np.float64)


def compose_depth_to_color(depth_rt: tuple[np.ndarray, np.ndarray],
                           color_rt: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Depth -> colour from reference -> depth and reference -> colour."""
    (Rd, td), (Rc, tc) = depth_rt, color_rt
    R = Rc @ Rd.T
    return R, tc - R @ td


def extrinsics_msg_rt(path: Path, topic: str, msg) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of a realsense-ros ``Extrinsics`` message (column-major rotation)."""
    rot = np.asarray(msg.rotation, dtype=np.float64).reshape(-1)
    tr = np.asarray(msg.translation, dtype=np.float64).reshape(-1)
    if rot.size != 9 or tr.size != 3:
        raise RecordingError(path, f"{topic}: extrinsics need 9 rotation and 3 translation values")
    R = rot.reshape(3, 3).T
    check_rotation(path, topic, R)
    return R, tr


def check_rotation(path: Path, what: str, R: np.ndarray) -> None:
    """RecordingError unless R is a rotation (orthonormal, det +1)."""
    if not (np.allclose(R @ R.T, np.eye(3), atol=1e-3) and np.linalg.det(R) > 0):
        raise RecordingError(path, f"{what}: not a rotation")


def parse_unit(value) -> float | None:
    """A depth unit in metres from an option value or property string; None if unusable."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if 0 < v < 1 else None


def tf_chain(edges: list[tuple[str, str, np.ndarray, np.ndarray]], src: str,
             dst: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, t) with X_dst = R X_src + t through a tf tree, or None when the frames do not connect.

    ``edges``: (parent, child, R, t) of ``TransformStamped`` messages, X_parent = R X_child + t."""
    graph: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = {}
    for parent, child, R, t in edges:
        graph.setdefault(child, []).append((parent, R, t))  # child coords -> parent coords
        graph.setdefault(parent, []).append((child, R.T, -R.T @ t))  # and back
    seen = {src: (np.eye(3), np.zeros(3))}
    todo = [src]
    while todo:
        frame = todo.pop(0)
        R0, t0 = seen[frame]
        for nxt, R, t in graph.get(frame, []):
            if nxt not in seen:
                seen[nxt] = (R @ R0, R @ t0 + t)
                todo.append(nxt)
    return seen.get(dst)


def tf_static_edges(msgs: list) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """The (parent, child, R, t) of every transform in ``tf2_msgs/TFMessage`` messages."""
    out = []
    for m in msgs:
        for ts in getattr(m, "transforms", []):
            R, t = transform_rt(ts.transform)
            out.append((str(ts.header.frame_id).lstrip("/"), str(ts.child_frame_id).lstrip("/"), R, t))
    return out
