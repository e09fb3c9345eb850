"""RealSense recordings in ROS bags: colour + depth paired by time, depth registered to colour.

Opening reads the bag's index and a few small messages (layout, camera_info, extrinsics, depth
unit, the first image of each stream to check its encoding); ``frames()`` then streams the two
image topics once, pairing by ``header.stamp`` (the bag's log time when the stamps are zero or
the two streams' stamps are in different clock domains) within half a colour frame period.

- Depth not on the colour grid (librealsense layout; realsense-ros ``depth/image_rect_raw``) is
  registered into the colour camera with the recorded extrinsics
  (:class:`~glovelabel.readers.registration.DepthRegistration`): ``auto`` / ``color`` give the
  colour camera made ideal (undistorted when its lens is distorted), ``color-raw`` the
  recorded colour image.
- Depth already aligned (``aligned_depth_to_color``, or depth whose camera_info has the colour
  camera's frame id) is on the recorded colour grid and passes through (``auto`` /
  ``color-raw``); ``color`` undistorts both when the colour lens is distorted.
Frame indices count every colour message in the bag, so a colour frame without a depth
partner leaves a gap. Depth unit: the librealsense ``Depth Units`` option, else
``depth_scale``, the sidecar, then millimetres (REP 118's 16UC1); 32FC1 depth is metres.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

import numpy as np

from glovelabel.camera import Intrinsics, depth_from_uint16
from glovelabel.errors import ConfigError, RecordingError
from glovelabel.readers.base import (
    Frame,
    PendingFrame,
    ReadOptions,
    Recording,
    check_registration,
    resolve_intrinsics,
    select,
    sidecar_depth_scale,
)
from glovelabel.readers.registration import DepthRegistration, depth_rays, undistort_maps
from glovelabel.readers.rosbag import calibration as cal
from glovelabel.readers.rosbag.bag import Bag, header_stamp, seek_index
from glovelabel.readers.rosbag.images import ImageError, color_rgb, depth_array, describe
from glovelabel.readers.rosbag.layout import Layout, find_layout
from glovelabel.readers.rosbag.pairing import PairCounts, pair_by_time

#: Pairing tolerance when the frame rate is unknown, seconds.
DEFAULT_TOLERANCE = 0.020
#: Seek (ROS 1 index) instead of reading from the start when frames(start=N) has N at least this.
SEEK_MIN_FRAMES = 30
#: Colour stamps the frame rate is estimated from when the recording does not say.
FPS_SAMPLE = 16
#: Log time read before the first wanted colour message when seeking, so its depth partner is read.
SEEK_MARGIN_NS = 1_000_000_000


class BagRecording(Recording):
    """A RealSense recording in a ROS 1 ``.bag`` or ROS 2 bag folder (see module docstring)."""

    format_name = "ros-bag"

    # long: one pass over the bag's calibration topics, in the order later steps need them
    def __init__(self, path: Path, *, intrinsics: Intrinsics | str | None = None, depth_scale: float | None = None,
                 intrinsics_file: Path | None = None, registration: str = "auto", color_topic: str | None = None,
                 depth_topic: str | None = None, **_ignored: Any):
        super().__init__(path)
        self._registration = registration
        with Bag(self.path) as bag:
            self._is2 = bag.is2
            topics = bag.topics
            layout = find_layout(self.path, topics, color_topic, depth_topic)
            self._layout = layout
            self._types = {t: topics[t][0] for t in (layout.color_topic, layout.depth_topic)}
            self.n_frames = topics[layout.color_topic][1] or None
            if not topics[layout.depth_topic][1]:
                raise RecordingError(self.path, f"depth topic {layout.depth_topic} has no messages")
            c0, d0 = bag.first(layout.color_topic), bag.first(layout.depth_topic)
            if c0 is None:
                raise RecordingError(self.path, f"colour topic {layout.color_topic} has no messages")
            rgb0, depth0 = self._decode(c0, d0)
            cinfo, dinfo = bag.first(layout.color_info), bag.first(layout.depth_info)
            self._color_times = bag.log_times(layout.color_topic)
            self._unit = self._depth_unit(bag, layout, depth_scale, intrinsics_file)
            # librealsense never records aligned depth (and leaves frame ids empty or "0")
            self._aligned = layout.aligned_by_name or (
                layout.kind != "librealsense" and cinfo is not None and dinfo is not None and bool(str(cinfo.header.frame_id))
                and str(cinfo.header.frame_id) == str(dinfo.header.frame_id))
            # Without calibration to register with, same-sized streams are taken as aligned (as
            # the container reader does); the source info says so.
            self._assumed_aligned = (not self._aligned and (cinfo is None or dinfo is None)
                                     and rgb0.shape[:2] == depth0.shape)
            self._aligned = self._aligned or self._assumed_aligned
            self._use_log_time = self._stamps_unusable(bag, layout)
            self.fps = self._fps(bag, layout)
            self._t0 = self._first_colour_time(bag)
            extr = None if self._aligned else self._extrinsics(bag, layout, cinfo, dinfo)
        ch, cw = rgb0.shape[:2]
        self.source_info.update({
            "layout": layout.kind, "bag": "ROS 2" if self._is2 else "ROS 1",
            "color_topic": layout.color_topic, "depth_topic": layout.depth_topic,
            "color_encoding": describe(c0), "depth_encoding": describe(d0),
            "color_size": [cw, ch], "depth_size": [int(depth0.shape[1]), int(depth0.shape[0])],
            "depth_unit_m": 1.0 if depth0.dtype == np.float32 else self._unit,
            "timestamps": "bag log time" if self._use_log_time else "header.stamp",
        })
        if self._aligned:
            self._open_aligned(cinfo, rgb0, depth0, intrinsics, intrinsics_file)
        else:
            self._open_registered(cinfo, dinfo, extr, rgb0, depth0)

    # -- opening ----------------------------------------------------------------------------
    def _decode(self, cmsg, dmsg) -> tuple[np.ndarray, np.ndarray]:
        try:
            rgb = color_rgb(cmsg)
        except ImageError as e:
            raise RecordingError(self.path, f"{self._layout.color_topic}: {e}") from None
        try:
            depth = depth_array(dmsg)
        except ImageError as e:
            raise RecordingError(self.path, f"{self._layout.depth_topic}: {e}") from None
        return rgb, depth

    def _fps(self, bag: Bag, layout: Layout) -> float | None:
        """The colour stream's rate: librealsense's stream info, else the median period of the
        first colour stamps (the bag's span also covers calibration messages written before)."""
        if layout.kind == "librealsense":
            info = bag.first(layout.color_topic[: -len("/image/data")] + "/info")
            fps = getattr(info, "fps", 0) if info is not None else 0
            if fps:
                return float(fps)
        stamps = []
        for _, t_log, raw in bag.raw_messages([layout.color_topic]):
            stamps.append(self._stamp(t_log, raw))
            if len(stamps) >= FPS_SAMPLE:
                break
        period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else 0.0
        return 1.0 / period if period > 0 else None

    def _depth_unit(self, bag: Bag, layout: Layout, depth_scale: float | None, intrinsics_file: Path | None) -> float:
        """Metres per depth step: the recording's Depth Units, else the override, sidecar, mm."""
        if layout.kind == "librealsense":
            sensor = layout.depth_topic.rsplit("/", 3)[0]
            opt = bag.first(f"{sensor}/option/Depth Units/value")
            unit = cal.parse_unit(getattr(opt, "data", None)) if opt is not None else None
            if unit is None:
                props = {getattr(m, "key", ""): getattr(m, "value", "") for m in bag.messages(f"{sensor}/property")} \
                    if f"{sensor}/property" in bag.topics else {}
                unit = cal.parse_unit(props.get("Depth Units"))
            if unit is not None:
                unit = float(f"{unit:.6g}")  # stored as float32: 0.0001 comes back as 9.9999997e-05
                self.source_info["depth_unit_source"] = "recording (Depth Units)"
                return unit
        scale = depth_scale if depth_scale is not None else sidecar_depth_scale(self.path, intrinsics_file)
        if scale is not None:
            if scale <= 0:
                raise ConfigError(f"{self.path}: depth_scale must be > 0, got {scale}")
            self.source_info["depth_unit_source"] = "depth_scale"
            return 1.0 / float(scale)
        self.source_info["depth_unit_source"] = "default (16UC1 = mm)"
        return 0.001

    def _stamps_unusable(self, bag: Bag, layout: Layout) -> bool:
        """Whether header stamps cannot pair the streams (zero, or clocks seconds apart)."""
        firsts = {}
        for topic, t_log, raw in bag.raw_messages([layout.color_topic, layout.depth_topic]):
            firsts.setdefault(topic, (header_stamp(raw, self._is2), t_log * 1e-9))
            if len(firsts) == 2:
                break
        if len(firsts) < 2:
            return False
        (sc, lc), (sd, ld) = firsts[layout.color_topic], firsts[layout.depth_topic]
        return sc == 0 or sd == 0 or abs(sc - sd) > 1.0 + abs(lc - ld)

    def _extrinsics(self, bag: Bag, layout: Layout, cinfo, dinfo) -> tuple[np.ndarray, np.ndarray]:
        if layout.kind == "librealsense":
            tfs = {}
            for topic in (layout.depth_topic, layout.color_topic):
                prefix = topic[: -len("/image/data")] + "/tf/"
                found = [t for t in bag.topics if t.startswith(prefix)]
                msg = bag.first(found[0]) if found else None
                if msg is None:
                    raise RecordingError(self.path, f"no extrinsics for {topic} (topic {prefix}<ref>): cannot "
                                         "register depth to colour")
                tfs[topic] = (found[0].rsplit("/", 1)[1], cal.transform_rt(msg))
            (gd, rt_d), (gc, rt_c) = tfs[layout.depth_topic], tfs[layout.color_topic]
            if gd != gc:
                raise RecordingError(self.path, f"depth and colour extrinsics have different references ({gd}, {gc})")
            R, t = cal.compose_depth_to_color(rt_d, rt_c)
            cal.check_rotation(self.path, "depth-to-colour extrinsics", R)
            return R, t
        msg = bag.first(layout.extrinsics_topic)
        if msg is not None:
            self.source_info["extrinsics_source"] = layout.extrinsics_topic
            return cal.extrinsics_msg_rt(self.path, layout.extrinsics_topic, msg)
        rt = None
        if "/tf_static" in bag.topics and cinfo is not None and dinfo is not None:
            frames = [str(m.header.frame_id).lstrip("/") for m in (dinfo, cinfo)]
            rt = cal.tf_chain(cal.tf_static_edges(bag.messages("/tf_static")), *frames)
            self.source_info["extrinsics_source"] = f"/tf_static ({frames[0]} -> {frames[1]})"
        if rt is None:
            raise RecordingError(self.path, f"depth {layout.depth_topic} is not aligned to colour and the bag has no "
                                 "extrinsics/depth_to_color topic nor a /tf_static linking the two cameras' frames: "
                                 "record them too, or record aligned_depth_to_color")
        cal.check_rotation(self.path, "/tf_static depth-to-colour", rt[0])
        return rt

    def _first_colour_time(self, bag: Bag) -> float:
        for _, t_log, raw in bag.raw_messages([self._layout.color_topic]):
            return self._stamp(t_log, raw)
        return 0.0

    def _stamp(self, t_log: int, raw: bytes) -> float:
        return t_log * 1e-9 if self._use_log_time else header_stamp(raw, self._is2)

    def _open_registered(self, cinfo, dinfo, extr, rgb0: np.ndarray, depth0: np.ndarray) -> None:
        lay = self._layout
        if cinfo is None or dinfo is None:
            missing = lay.color_info if cinfo is None else lay.depth_info
            raise RecordingError(self.path, f"no camera_info for {lay.color_topic if cinfo is None else lay.depth_topic}"
                                 f" ({missing or 'no topic beside it'}): cannot register depth to colour")
        check_registration(self.path, self._registration, ("auto", "color", "color-raw"))
        self.depth_cam = cal.camera_from_info(self.path, lay.depth_info, dinfo)
        self.color_cam = cal.camera_from_info(self.path, lay.color_info, cinfo, *extr)
        for cam, arr, topic in ((self.depth_cam, depth0, lay.depth_topic), (self.color_cam, rgb0, lay.color_topic)):
            if (cam.width, cam.height) != (arr.shape[1], arr.shape[0]):
                raise RecordingError(self.path, f"{topic} images are {arr.shape[1]}x{arr.shape[0]} but its "
                                     f"camera_info says {cam.width}x{cam.height}")
        self._undistort = self._registration != "color-raw"
        self._rays = depth_rays(self.depth_cam)
        self.source_info.update({
            "color_K": self.color_cam.K.tolist(), "color_dist": self.color_cam.dist.tolist(),
            "color_lens": self.color_cam.model, "depth_K": self.depth_cam.K.tolist(),
            "depth_dist": self.depth_cam.dist.tolist(), "depth_lens": self.depth_cam.model,
            "depth_to_color_R": self.color_cam.R.tolist(), "depth_to_color_t_m": self.color_cam.t.tolist(),
            "intrinsics_source": "recording (camera_info)",
        })
        self._build(1.0)

    def _build(self, scale: float) -> None:
        out = (round(self.color_cam.width * scale), round(self.color_cam.height * scale))
        self._reg = DepthRegistration(self.depth_cam, self.color_cam, out, undistort=self._undistort, rays=self._rays)
        self.intrinsics = self._reg.out_intrinsics
        grid = "recorded (distorted)" if not self._undistort and not self.color_cam.is_pinhole else (
            "undistorted" if not self.color_cam.is_pinhole else "pinhole")
        self.source_info["registration"] = (f"depth reprojected into the {grid} colour camera at {out[0]}x{out[1]}, "
                                            f"z-buffer, {self._reg.footprint}x{self._reg.footprint} px splat")

    def _open_aligned(self, cinfo, rgb0: np.ndarray, depth0: np.ndarray, intrinsics, intrinsics_file) -> None:
        check_registration(self.path, self._registration, ("auto", "color", "color-raw"))
        if rgb0.shape[:2] != depth0.shape:
            raise RecordingError(self.path, f"aligned depth {self._layout.depth_topic} is {depth0.shape[1]}x"
                                 f"{depth0.shape[0]} but colour is {rgb0.shape[1]}x{rgb0.shape[0]}")
        h, w = depth0.shape
        cam = cal.camera_from_info(self.path, self._layout.color_info, cinfo) if cinfo is not None else None
        self.intrinsics, src = resolve_intrinsics(self.path, w, h, from_recording=cam.intrinsics if cam else None,
                                                  intrinsics=intrinsics, intrinsics_file=intrinsics_file)
        self._maps = None
        if self._registration == "color" and cam is not None and not cam.is_pinhole:
            self._maps = undistort_maps(cam, self.intrinsics.K, (w, h))
        self.source_info.update({
            "intrinsics_source": "recording (camera_info)" if cam else src,
            "registration": ("same-sized colour and depth without camera_info, taken as aligned"
                             if self._assumed_aligned else "depth aligned to colour by the recorder") + (
                "; both undistorted" if self._maps is not None else ""),
        })
        if cam is not None:
            self.source_info.update({"color_K": cam.K.tolist(), "color_dist": cam.dist.tolist(),
                                     "color_lens": cam.model})

    def set_scale(self, scale: float) -> None:
        """Shrink the common grid; registered depth is reprojected straight onto the smaller grid."""
        if self._aligned:
            return super().set_scale(scale)
        if not 0 < scale <= 1:
            raise ConfigError(f"{self.path}: scale must be in (0, 1], got {scale}")
        if scale != 1:
            self._build(scale)
            self.source_info["scale"] = scale

    # -- reading ---------------------------------------------------------------------------
    def _frames(self, start: int, end: int | None, every: int, options: ReadOptions) -> Iterator[Frame]:
        lay = self._layout
        tol = 0.5 / self.fps if self.fps else DEFAULT_TOLERANCE
        counts = PairCounts()
        with Bag(self.path) as bag:
            start_ns, first = None, 0
            if self._color_times and start >= SEEK_MIN_FRAMES and start < len(self._color_times):
                start_ns, first = seek_index(self._color_times, start, SEEK_MARGIN_NS)
            items = ((topic == lay.color_topic, self._stamp(t, raw), raw)
                     for topic, t, raw in bag.raw_messages([lay.color_topic, lay.depth_topic], start_ns))
            try:
                for p in pair_by_time(items, tol, counts, first_index=first):
                    if end is not None and p.index >= end:
                        break
                    if not select(p.index, start, end, every):
                        continue
                    decoded = self._decode_pair(bag, p.color, p.depth)
                    if decoded is None:
                        continue
                    ts = p.t - self._t0
                    if options.defer_convert:
                        yield PendingFrame(p.index, ts, lambda i=p.index, t=ts, d=decoded: self._convert(i, t, *d,
                                                                                                       options))
                    else:
                        yield self._convert(p.index, ts, *decoded, options)
            finally:
                self.source_info["unpaired_color"] = counts.unpaired_color
                self.source_info["unpaired_depth"] = counts.unpaired_depth

    def _decode_pair(self, bag: Bag, craw: bytes, draw: bytes) -> tuple[np.ndarray, np.ndarray] | None:
        """(RGB, depth) of one pair; None (counted in n_skipped) when an image does not decode."""
        cmsg = bag.deserialize(craw, self._types[self._layout.color_topic])
        dmsg = bag.deserialize(draw, self._types[self._layout.depth_topic])
        try:
            return color_rgb(cmsg), depth_array(dmsg)
        except ImageError:
            self.n_skipped += 1
            return None

    def _convert(self, index: int, ts: float, rgb: np.ndarray, depth: np.ndarray, options: ReadOptions) -> Frame:
        unit = 1.0 if depth.dtype == np.float32 else self._unit
        if not self._aligned:
            return Frame(index, ts, self._reg.color(rgb), self._reg.register(depth, unit))
        if self._maps is not None:
            import cv2

            rgb = cv2.remap(rgb, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            depth = cv2.remap(depth, self._maps[0], self._maps[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        if depth.dtype == np.float32:
            return Frame(index, ts, rgb, depth)
        metres = depth_from_uint16(depth, unit) if options.depth_metres else None
        return Frame(index, ts, rgb, metres, depth_raw=depth, depth_unit_m=unit)

