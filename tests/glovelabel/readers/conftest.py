"""Fixtures for the reader tests: small synthetic scenes and recordings written on the fly."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from glovelabel.camera import Intrinsics

H, W = 48, 64
INTR = Intrinsics(60.0, 61.0, 31.5, 23.5, W, H)


def scene(i: int, h: int = H, w: int = W) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``i`` of a moving scene: (uint8 RGB colour, uint16 depth in mm).

    A near square (500 + i mm) on a far ramp background; the square is bright in colour so
    colour and depth edges coincide.
    """
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    depth = (900 + 2 * jj + i).astype(np.uint16)
    x0 = 8 + 2 * i
    square = (jj >= x0) & (jj < x0 + 16) & (ii >= 12) & (ii < 32)
    depth[square] = 500 + i
    depth[:2, :2] = 0  # a few invalid pixels
    color = np.zeros((h, w, 3), np.uint8)
    color[..., 2] = 60
    color[square] = (230, 200, 40)
    return color, depth


def write_r3d(path: Path, n: int = 3, *, w: int = 64, h: int = 48, dw: int = 16, dh: int = 12,
              K=(60.0, 0, 0, 0, 61.0, 0, 31.5, 23.5, 1), skip: tuple[str, ...] = (),
              bad_depth: tuple[int, ...] = (), conf=None) -> dict:
    """A tiny Record3D .r3d; returns the depth maps (metres) and colours it stored."""
    import cv2
    import liblzfse

    rng = np.random.default_rng(1)
    depths, colors = [], []
    meta = {"w": w, "h": h, "dw": dw, "dh": dh, "fps": 60, "K": list(K),
            "frameTimestamps": [100.0 + i / 60 for i in range(n)]}
    with zipfile.ZipFile(path, "w") as z:
        if "metadata" not in skip:
            z.writestr("metadata", json.dumps(meta))
        for i in range(n):
            d = (0.4 + 0.05 * i + 0.01 * rng.random((dh, dw))).astype(np.float32)
            d[0, 0] = np.nan
            color = np.zeros((h, w, 3), np.uint8)
            color[:, : w // 2] = (200, 30, 30)
            color[:, w // 2:] = (20, 40, 220)
            depths.append(d)
            colors.append(color)
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(color, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
            z.writestr(f"rgbd/{i}.jpg", jpg.tobytes())
            if not (i == n - 1 and "depth" in skip):
                data = b"\x00garbage" if i in bad_depth else liblzfse.compress(d.tobytes())
                z.writestr(f"rgbd/{i}.depth", data)
            c = np.full((dh, dw), 2, np.uint8) if conf is None else conf(i)
            if c is not None:
                z.writestr(f"rgbd/{i}.conf", liblzfse.compress(np.ascontiguousarray(c, np.uint8).tobytes()))
    return {"depths": depths, "colors": colors, "meta": meta}


@pytest.fixture
def container_factory(tmp_path):
    """Write an RGBD container of ``n`` scene frames; keyword args go to the writer."""
    from glovelabel.synth.formats import write_rgbd_container

    def make(name: str = "rec.mkv", n: int = 6, depth_fn=None, **kw) -> Path:
        frames = [scene(i) for i in range(n)]
        depths = [depth_fn(d) if depth_fn else d for _, d in frames]
        kw.setdefault("intrinsics", INTR)
        if name.endswith(".mov"):
            kw.setdefault("depth_codec", "png")
        return write_rgbd_container(tmp_path / name, [c for c, _ in frames], depths, **kw)

    return make


# -- RealSense bags, written with rosbags' writers ------------------------------------------
#: depth camera (pinhole, like a D4xx depth stream) and colour camera of the bag tests
RS_DEPTH_K = (52.0, 52.0, 31.5, 23.5)
RS_COLOR_K = (70.0, 70.5, 40.0, 29.0)
RS_DEPTH_SIZE, RS_COLOR_SIZE = (64, 48), (80, 60)
#: depth -> colour: a few degrees about y and a 5 cm baseline (X_c = R X_d + t, metres)
_ANG = np.deg2rad(3.0)
RS_R = np.array([[np.cos(_ANG), 0, np.sin(_ANG)], [0, 1, 0], [-np.sin(_ANG), 0, np.cos(_ANG)]])
RS_T = np.array([-0.05, 0.002, 0.001])
BOX_Z, WALL_Z = 0.6, 1.0
BOX_RGB, WALL_RGB = (230, 40, 40), (30, 60, 200)


def box_rect(i: int) -> tuple[float, float, float, float]:
    """x0, x1, y0, y1 (metres, depth-camera frame, at z = BOX_Z) of the box in frame ``i``."""
    return -0.12 + 0.01 * i, 0.04 + 0.01 * i, -0.09, 0.07


def rs_depth_m(i: int) -> np.ndarray:
    """Depth (metres) the pinhole depth camera sees in frame ``i``: the box before a wall."""
    fx, fy, cx, cy = RS_DEPTH_K
    w, h = RS_DEPTH_SIZE
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    x, y = (jj - cx) / fx * BOX_Z, (ii - cy) / fy * BOX_Z
    x0, x1, y0, y1 = box_rect(i)
    return np.where((x >= x0) & (x < x1) & (y >= y0) & (y < y1), BOX_Z, WALL_Z)


def rs_color(i: int, dist=None) -> np.ndarray:
    """Colour the colour camera sees in frame ``i`` (ray cast against the box, independent of
    the reader's registration): box pixels BOX_RGB, the wall WALL_RGB. ``dist`` = (k1, k2, p1,
    p2, k3): the image a lens with librealsense's (Modified / Inverse) Brown-Conrady records."""
    fx, fy, cx, cy = RS_COLOR_K
    w, h = RS_COLOR_SIZE
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    x, y = (jj - cx) / fx, (ii - cy) / fy
    if dist is not None:
        x, y = undistort_rs(x, y, dist)
    rays = np.stack([x, y, np.ones_like(x, float)], -1)  # colour frame
    rd = rays @ RS_R  # R^T r for each ray: the direction in the depth frame
    od = -RS_R.T @ RS_T  # the colour camera's centre in the depth frame
    s = (BOX_Z - od[2]) / rd[..., 2]
    p = od + s[..., None] * rd
    x0, x1, y0, y1 = box_rect(i)
    hit = (p[..., 0] >= x0) & (p[..., 0] < x1) & (p[..., 1] >= y0) & (p[..., 1] < y1)
    out = np.empty((h, w, 3), np.uint8)
    out[:] = WALL_RGB
    out[hit] = BOX_RGB
    return out


def ramp_image(dist=None) -> np.ndarray:
    """A colour image whose red and green encode the undistorted normalised x and y of each
    pixel (128 + 150 x, 128 + 150 y), as a lens with ``dist`` (see :func:`rs_color`) records it."""
    fx, fy, cx, cy = RS_COLOR_K
    w, h = RS_COLOR_SIZE
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    x, y = (jj - cx) / fx, (ii - cy) / fy
    if dist is not None:
        x, y = undistort_rs(x, y, dist)
    out = np.zeros((h, w, 3), np.uint8)
    out[..., 0] = np.clip(np.rint(128 + 150 * x), 0, 255)
    out[..., 1] = np.clip(np.rint(128 + 150 * y), 0, 255)
    out[..., 2] = 90
    return out


def distort_rs(x, y, c):
    """rs2_project_point_to_pixel's Modified / Inverse Brown-Conrady on normalised coordinates."""
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 ** 3
    x, y = x * f, y * f
    return x + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x), y + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)


def undistort_rs(xd, yd, c):
    """Inverse of :func:`distort_rs` by Newton steps with a numerical Jacobian."""
    x, y = np.array(xd, float), np.array(yd, float)
    for _ in range(20):
        fx0, fy0 = distort_rs(x, y, c)
        e = 1e-7
        ax, ay = distort_rs(x + e, y, c)
        bx, by = distort_rs(x, y + e, c)
        j11, j21, j12, j22 = (ax - fx0) / e, (ay - fy0) / e, (bx - fx0) / e, (by - fy0) / e
        det = j11 * j22 - j12 * j21
        rx, ry = fx0 - xd, fy0 - yd
        x, y = x - (j22 * rx - j12 * ry) / det, y - (-j21 * rx + j11 * ry) / det
    return x, y


def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    w = np.sqrt(max(1e-12, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    return ((R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w)


class BagWriter:
    """rosbags writer for one ROS 1 bag or ROS 2 folder, serialising with a matching typestore."""

    def __init__(self, path: Path, ros2: bool = False, storage: str = "sqlite3"):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros2 = ros2
        self.ts = get_typestore(Stores.LATEST if ros2 else Stores.ROS1_NOETIC)
        self.ts.register(get_types_from_msg("uint32 fps\nstring encoding\nbool is_recommended\n",
                                            "realsense_msgs/msg/StreamInfo"))
        self.ts.register(get_types_from_msg("float64[9] rotation\nfloat64[3] translation\n",
                                            "realsense2_camera_msgs/msg/Extrinsics"))
        if ros2:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer(path, version=9, storage_plugin=plugin)
        else:
            from rosbags.rosbag1 import Writer

            self.w = Writer(path)
        self.conns: dict[str, object] = {}
        self.T = self.ts.types

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def write(self, topic: str, msg, t_ns: int) -> None:
        typ = msg.__msgtype__
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, typ, typestore=self.ts)
        data = self.ts.serialize_cdr(msg, typ) if self.ros2 else self.ts.serialize_ros1(msg, typ)
        self.w.write(self.conns[topic], t_ns, data)

    def header(self, t: float, frame: str = "0"):
        sec = int(t)
        stamp = self.T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
        if self.ros2:
            return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)

    def image(self, t: float, arr: np.ndarray, encoding: str, frame: str = "0"):
        h, w = arr.shape[:2]
        data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
        return self.T["sensor_msgs/msg/Image"](header=self.header(t, frame), height=h, width=w, encoding=encoding,
                                               is_bigendian=0, step=data.size // h, data=data)

    def camera_info(self, K4, size, model: str, D=(0, 0, 0, 0, 0), frame: str = "0"):
        fx, fy, cx, cy = K4
        K = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float)
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        kw = dict(header=self.header(0.0, frame), height=size[1], width=size[0], distortion_model=model,
                  binning_x=0, binning_y=0, roi=roi)
        arrays = {"D": np.array(D, float), "K": K, "R": np.eye(3).reshape(-1), "P": np.zeros(12)}
        kw.update({k.lower() if self.ros2 else k: v for k, v in arrays.items()})
        return self.T["sensor_msgs/msg/CameraInfo"](**kw)

    def transform(self, R: np.ndarray, t: np.ndarray):
        x, y, z, w = _quaternion(R)
        return self.T["geometry_msgs/msg/Transform"](
            translation=self.T["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=self.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w))


def frame_times(n: int, fps: float = 30.0, t0: float = 1000.0, drift: float = 0.0, offset: float = 0.0):
    """Stamps of ``n`` frames: ``t0 + offset + k / fps`` plus ``drift`` seconds per frame."""
    return [t0 + offset + k / fps + drift * k for k in range(n)]


# long: the librealsense layout is many small topics, written in the recorder's order
def write_librealsense_bag(path: Path, n: int = 6, *, unit: float = 0.0001, drop_depth: tuple[int, ...] = (),
                           drop_color: tuple[int, ...] = (), depth_drift: float = 0.0, depth_offset: float = 0.002,
                           option_style: str = "option", color_encoding: str = "rgb8", with_tf: bool = True,
                           with_depth: bool = True, color_dist=None, color_fn=None) -> Path:
    """A RealSense Viewer-style ROS 1 bag (file version 3): depth on sensor_0 in ``unit``
    metres per step, colour (``color_encoding``) on sensor_1, depth -> colour RS_R, RS_T;
    ``color_dist``: the colour lens' Inverse Brown-Conrady coefficients (default none);
    ``color_fn(k)``: the recorded colour image of frame k instead of the scene's."""
    with BagWriter(path) as b:
        T = b.T
        b.write("/file_version", T["std_msgs/msg/UInt32"](data=3), 0)
        b.write("/device_0/info", T["diagnostic_msgs/msg/KeyValue"](key="Name", value="Intel RealSense D435"), 0)
        b.write("/device_0/sensor_0/info", T["diagnostic_msgs/msg/KeyValue"](key="Name", value="Stereo Module"), 0)
        if option_style == "option":
            b.write("/device_0/sensor_0/option/Depth Units/value", T["std_msgs/msg/Float32"](data=unit), 0)
        elif option_style == "property":
            b.write("/device_0/sensor_0/property",
                    T["diagnostic_msgs/msg/KeyValue"](key="Depth Units", value=f"{unit:.6f}"), 0)
        streams = [("/device_0/sensor_1/Color_0", RS_COLOR_K, RS_COLOR_SIZE, "Inverse Brown Conrady", RS_R, RS_T)]
        cdist = (0, 0, 0, 0, 0) if color_dist is None else tuple(color_dist)
        if with_depth:
            streams.insert(0, ("/device_0/sensor_0/Depth_0", RS_DEPTH_K, RS_DEPTH_SIZE, "Brown Conrady", np.eye(3),
                               np.zeros(3)))
        for prefix, K, size, model, R, t in streams:
            b.write(prefix + "/info", T["realsense_msgs/msg/StreamInfo"](fps=30, encoding="x", is_recommended=True), 0)
            b.write(prefix + "/info/camera_info", b.camera_info(K, size, model, D=cdist if "Color" in prefix
                                                                else (0, 0, 0, 0, 0)), 0)
            if with_tf:
                b.write(prefix + "/tf/0", b.transform(R, t), 0)
        tc = frame_times(n)
        td = frame_times(n, drift=depth_drift, offset=depth_offset)
        for k in range(n):
            if k not in drop_color:
                rgb = _encode_color(rs_color(k, color_dist) if color_fn is None else color_fn(k), color_encoding)
                b.write("/device_0/sensor_1/Color_0/image/data", b.image(tc[k], rgb, color_encoding),
                        int((tc[k] - 999) * 1e9))
            if with_depth and k not in drop_depth:
                raw = np.round(rs_depth_m(k) / unit).astype(np.uint16)
                b.write("/device_0/sensor_0/Depth_0/image/data", b.image(td[k], raw, "mono16"),
                        int((td[k] - 999) * 1e9) + 1000)
    return path


def _encode_color(rgb: np.ndarray, encoding: str) -> np.ndarray:
    if encoding == "bgr8":
        return rgb[..., ::-1]
    if encoding == "rgb8":
        return rgb
    return rgb[..., 0]  # anything else: one plane, for "unknown encoding" tests


# long: one writer for the realsense-ros variants (ROS 1 / 2, storage, aligned, compressed, tf)
def write_realsense_ros_bag(path: Path, n: int = 6, *, ros2: bool = True, aligned: bool = False,
                            storage: str = "sqlite3", ns: str = "/camera/camera", drop_depth: tuple[int, ...] = (),
                            depth_drift: float = 0.0, extrinsics: str = "topic", compressed: bool = False) -> Path:
    """A realsense-ros bag (ROS 2 folder, or ROS 1 ``.bag`` with ``ros2=False``): rgb8 colour,
    16UC1 mm depth (aligned: on the colour grid, made by an independent per-pixel ray cast),
    camera_info beside each, depth -> colour as the ``extrinsics/depth_to_color`` topic
    (``extrinsics="topic"``), a /tf_static tree (``"tf"``) or not at all (``"none"``);
    ``compressed``: PNG ``/compressed`` colour and ``/compressedDepth`` depth instead of raw."""
    import cv2

    cf, df = "camera_color_optical_frame", "camera_depth_optical_frame"
    with BagWriter(path, ros2=ros2, storage=storage) as b:
        T = b.T
        b.write(f"{ns}/color/camera_info", b.camera_info(RS_COLOR_K, RS_COLOR_SIZE, "plumb_bob", frame=cf), 1)
        dtopic = f"{ns}/aligned_depth_to_color" if aligned else f"{ns}/depth"
        dK, dsize, dframe = (RS_COLOR_K, RS_COLOR_SIZE, cf) if aligned else (RS_DEPTH_K, RS_DEPTH_SIZE, df)
        b.write(f"{dtopic}/camera_info", b.camera_info(dK, dsize, "plumb_bob", frame=dframe), 1)
        if extrinsics == "topic":
            b.write(f"{ns}/extrinsics/depth_to_color", T["realsense2_camera_msgs/msg/Extrinsics"](
                rotation=RS_R.T.reshape(-1).copy(), translation=RS_T.copy()), 1)
        elif extrinsics == "tf":  # camera_link -> both optical frames, as the wrapper publishes them
            r_opt = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
            links = [(df, r_opt, np.zeros(3)), (cf, r_opt @ RS_R.T, -r_opt @ RS_R.T @ RS_T)]
            tfs = [T["geometry_msgs/msg/TransformStamped"](header=b.header(0.0, "camera_link"), child_frame_id=c,
                                                          transform=b.transform(R, t)) for c, R, t in links]
            b.write("/tf_static", T["tf2_msgs/msg/TFMessage"](transforms=tfs), 1)
        tc, td = frame_times(n), frame_times(n, drift=depth_drift, offset=0.001)
        for k in range(n):
            rgb = rs_color(k)
            if compressed:
                png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].reshape(-1)
                msg = T["sensor_msgs/msg/CompressedImage"](header=b.header(tc[k], cf), format="rgb8; png compressed "
                                                           "bgr8", data=png)
                b.write(f"{ns}/color/image_raw/compressed", msg, int(tc[k] * 1e9) + 3_000_000)
            else:
                b.write(f"{ns}/color/image_raw", b.image(tc[k], rgb, "rgb8", cf), int(tc[k] * 1e9) + 3_000_000)
            if k in drop_depth:
                continue
            d = np.round((aligned_depth_m(k) if aligned else rs_depth_m(k)) * 1000).astype(np.uint16)
            image = f"{dtopic}/image_raw" if aligned else f"{dtopic}/image_rect_raw"
            if compressed:
                data = np.concatenate([np.zeros(12, np.uint8), cv2.imencode(".png", d)[1].reshape(-1)])
                msg = T["sensor_msgs/msg/CompressedImage"](header=b.header(td[k], dframe),
                                                           format="16UC1; compressedDepth png", data=data)
                b.write(image + "/compressedDepth", msg, int(td[k] * 1e9) + 4_000_000)
            else:
                b.write(image, b.image(td[k], d, "16UC1", dframe), int(td[k] * 1e9) + 4_000_000)
    return path


def aligned_depth_m(i: int) -> np.ndarray:
    """Depth (metres, colour-camera z) of frame ``i`` on the colour grid, by ray casting the box
    and the wall (z_d = WALL_Z) from the colour camera: what an aligned depth stream holds."""
    fx, fy, cx, cy = RS_COLOR_K
    w, h = RS_COLOR_SIZE
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(jj - cx) / fx, (ii - cy) / fy, np.ones_like(jj, float)], -1)
    rd, od = rays @ RS_R, -RS_R.T @ RS_T
    x0, x1, y0, y1 = box_rect(i)
    s_box = (BOX_Z - od[2]) / rd[..., 2]
    p = od + s_box[..., None] * rd
    hit = (p[..., 0] >= x0) & (p[..., 0] < x1) & (p[..., 1] >= y0) & (p[..., 1] < y1)
    s_wall = (WALL_Z - od[2]) / rd[..., 2]
    return np.where(hit, s_box, s_wall)  # s is the colour-frame z (rays have z = 1)
