"""Write RGBD recordings in the container layout of docs/formats/recording.md, plus ground truth.

A recording is one file (QuickTime ``.mov`` or Matroska ``.mkv``) with two video streams:

- stream 0, colour: H.264 (libx264) yuv420p, stream title ``COLOR``;
- stream 1, depth: lossless 16-bit grayscale in millimetres (0 = invalid), title ``DEPTH``:
  PNG gray16be in ``.mov`` (this FFmpeg's mov muxer refuses FFV1), FFV1 gray16le in ``.mkv``;

and container metadata ``intrinsics`` (JSON, pixels at the stored resolution), ``depth_unit_m``
and ``generator``. The same intrinsics JSON goes to the sidecar ``<stem>.intrinsics.json``.
Ground truth for synthetic recordings goes to ``<stem>.gt.h5`` (see :class:`GroundTruthWriter`).
Everything is written to temporary files and renamed into place only when complete.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Iterator

import numpy as np

from glovelabel.camera import Intrinsics, depth_to_uint16
from glovelabel.errors import InputError

#: Unit of the stored depth values (millimetres).
DEPTH_UNIT_M = 0.001
GT_SCHEMA = "glovelabel.synth_gt"
GT_SCHEMA_VERSION = 1
SUFFIXES = (".mov", ".mkv")


@dataclass(frozen=True)
class ContainerLayout:
    """Muxer and codec choices for one container type."""

    format: str          # FFmpeg muxer name
    color_codec: str
    color_options: tuple[tuple[str, str], ...]
    depth_codec: str
    depth_pix_fmt: str
    depth_options: tuple[tuple[str, str], ...]
    container_options: tuple[tuple[str, str], ...]


# x264: no B-frames (pts == dts, frame i of colour pairs with frame i of depth in decode order),
# a keyframe every second for seeking, and fastdecode (no CABAC / deblocking) because ingest
# must decode well above 150 frames/s on two cores.
_X264 = (("preset", "veryfast"), ("tune", "fastdecode"), ("crf", "20"), ("bf", "0"), ("g", "30"))

LAYOUTS = {
    # movflags=use_metadata_tags: without it the mov muxer drops custom container keys.
    # PNG without row prediction: on noisy SL depth it was both the smallest and the fastest
    # to decode of none/sub/up/paeth (~400-650 depth frames/s on one core here).
    ".mov": ContainerLayout("mov", "libx264", _X264, "png", "gray16be", (("pred", "none"),),
                            (("movflags", "use_metadata_tags"),)),
    # Matroska refuses PNG here. FFV1 version 3, intra only, 4 slices (so decoding can thread);
    # it decodes at only ~100 depth frames/s on this machine, so .mov is the fast default.
    ".mkv": ContainerLayout("matroska", "libx264", _X264, "ffv1", "gray16le",
                            (("level", "3"), ("slices", "4"), ("g", "1"), ("context", "0")), ()),
}


def sidecar_paths(path: str | os.PathLike) -> dict[str, Path]:
    """The files belonging to recording ``path``: itself, ``.gt.h5`` and ``.intrinsics.json``."""
    p = Path(path)
    return {"recording": p, "gt": p.with_suffix(".gt.h5"), "intrinsics": p.with_suffix(".intrinsics.json")}


def check_output(path: str | os.PathLike, force: bool, with_gt: bool = True) -> dict[str, Path]:
    """Validate an output recording path before any work starts; return :func:`sidecar_paths`.

    Raises InputError for an unsupported extension, an existing file without ``force``, or a
    folder that cannot be created or written.
    """
    paths = sidecar_paths(path)
    if not with_gt:
        paths.pop("gt")
    out = paths["recording"]
    if out.suffix.lower() not in SUFFIXES:
        raise InputError(out, f"unsupported recording extension {out.suffix!r} (use .mov or .mkv)")
    for p in paths.values():
        if p.is_dir():
            raise InputError(p, "is a directory")
        if p.exists() and not force:
            raise InputError(p, "already exists (pass --force to overwrite)")
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(parent, f"cannot create output folder ({e.strerror or e})") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(parent, "output folder is not writable")
    return paths


class RecordingWriter:
    """Stream colour + depth frames into a recording (use :func:`create_recording`)."""

    def __init__(self, path: Path, suffix: str, intr: Intrinsics, fps: int, metadata: dict[str, str]):
        import av

        self.layout = LAYOUTS[suffix.lower()]
        self.intr = intr
        self.fps = int(fps)
        self.n = 0
        self._c = av.open(str(path), "w", format=self.layout.format,
                          options=dict(self.layout.container_options))
        for k, v in metadata.items():
            self._c.metadata[k] = v
        rate = Fraction(self.fps, 1)
        self._color = self._c.add_stream(self.layout.color_codec, rate=rate,
                                         options=dict(self.layout.color_options))
        self._depth = self._c.add_stream(self.layout.depth_codec, rate=rate,
                                         options=dict(self.layout.depth_options))
        for s, title, fmt in ((self._color, "COLOR", "yuv420p"), (self._depth, "DEPTH", self.layout.depth_pix_fmt)):
            s.width, s.height = intr.width, intr.height
            s.pix_fmt = fmt
            s.time_base = Fraction(1, self.fps)
            # mkv keeps "title"; mov returns it as "name" and also stores the handler name.
            s.metadata["title"] = title
            s.metadata["handler_name"] = title

    def write(self, rgb: np.ndarray, depth_mm: np.ndarray) -> None:
        """Append one frame: ``rgb`` uint8 HxWx3, ``depth_mm`` uint16 HxW millimetres (0 invalid)."""
        import av

        h, w = self.intr.height, self.intr.width
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"colour frame must be uint8 {h}x{w}x3, got {rgb.dtype} {rgb.shape}")
        if depth_mm.shape != (h, w) or depth_mm.dtype != np.uint16:
            raise ValueError(f"depth frame must be uint16 {h}x{w}, got {depth_mm.dtype} {depth_mm.shape}")
        cf = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        df = av.VideoFrame.from_ndarray(np.ascontiguousarray(depth_mm), format=self.layout.depth_pix_fmt)
        for f in (cf, df):
            f.pts = self.n
            f.time_base = Fraction(1, self.fps)
        for p in self._color.encode(cf):
            self._c.mux(p)
        for p in self._depth.encode(df):
            self._c.mux(p)
        self.n += 1

    def close(self) -> None:
        """Flush both encoders and finish the container."""
        for s in (self._color, self._depth):
            for p in s.encode(None):
                self._c.mux(p)
        self._c.close()


class GroundTruthWriter:
    """HDF5 ground truth of a synthetic recording (layout in docs/formats/recording.md).

    Datasets: ``labels`` (N,H,W) uint8 (0 background, 1 left, 2 right) on the depth pixel grid,
    one frame per chunk, gzip; ``joints_left`` / ``joints_right`` (N,21,3) float32 metres,
    camera space, MSRA joint order, NaN when the hand is not visible; ``visible_left`` /
    ``visible_right`` (N,) bool; ``timestamps`` (N,) float64 seconds; ``glove_hsv_left`` /
    ``glove_hsv_right`` (N,3) float32 OpenCV HSV (H 0-180, S and V 0-255) of the glove's albedo
    in that frame (the hue drifts); ``light`` (N,4) float32 intensity + direction.
    """

    def __init__(self, path: Path, n_frames: int, intr: Intrinsics, attrs: dict):
        import h5py

        self.n_frames = int(n_frames)
        self._f = h5py.File(path, "w")
        f = self._f
        f.attrs["schema"] = GT_SCHEMA
        f.attrs["schema_version"] = GT_SCHEMA_VERSION
        f.attrs["intrinsics"] = intr.to_json()
        for k, v in attrs.items():
            f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list, tuple)) else v
        n, h, w = self.n_frames, intr.height, intr.width
        f.create_dataset("labels", (n, h, w), np.uint8, chunks=(1, h, w), compression="gzip", compression_opts=1)
        for side in ("left", "right"):
            f.create_dataset(f"joints_{side}", (n, 21, 3), np.float32, fillvalue=np.nan)
            f.create_dataset(f"visible_{side}", (n,), bool)
            f.create_dataset(f"glove_hsv_{side}", (n, 3), np.float32, fillvalue=np.nan)
        f.create_dataset("timestamps", (n,), np.float64)
        f.create_dataset("light", (n, 4), np.float32, fillvalue=np.nan)
        f["labels"].attrs["meaning"] = "0 background, 1 left hand, 2 right hand; depth pixel grid"
        f["joints_left"].attrs["unit"] = "m"
        f["joints_right"].attrs["unit"] = "m"
        f["timestamps"].attrs["unit"] = "s"

    def write(self, i: int, labels: np.ndarray, joints: dict, visible: dict, timestamp: float,
              glove_hsv: dict | None = None, light: np.ndarray | None = None) -> None:
        """Store frame ``i`` (joints in metres; a side missing or not visible stays NaN)."""
        f = self._f
        f["labels"][i] = labels
        f["timestamps"][i] = timestamp
        for side in ("left", "right"):
            vis = bool(visible.get(side, False))
            f[f"visible_{side}"][i] = vis
            if vis and side in joints:
                f[f"joints_{side}"][i] = np.asarray(joints[side], dtype=np.float32)
            if glove_hsv and side in glove_hsv:
                f[f"glove_hsv_{side}"][i] = np.asarray(glove_hsv[side], dtype=np.float32)
        if light is not None:
            f["light"][i] = np.asarray(light, dtype=np.float32)

    def close(self, n_written: int) -> None:
        """Mark the file complete (attribute ``complete`` = True) and close it."""
        self._f.attrs["n_frames"] = int(n_written)
        self._f.attrs["complete"] = True
        self._f.close()


@contextlib.contextmanager
def _atomic(path: Path) -> Iterator[Path]:
    from glovelabel.atomic import atomic_path

    # keep the real extension last so nothing guesses a format from ".tmp"
    with atomic_path(path, suffix=".tmp" + path.suffix) as tmp:
        yield tmp


@contextlib.contextmanager
def create_recording(path: str | os.PathLike, intr: Intrinsics, fps: int, generator: str,
                   gt_frames: int | None = None, gt_attrs: dict | None = None,
                   extra_metadata: dict[str, str] | None = None):
    """Open a recording (and optionally its ground truth) for writing, atomically.

    Yields ``(RecordingWriter, GroundTruthWriter | None)``. On success the ground truth and
    the intrinsics sidecar are renamed into place first and the recording last, so an existing
    recording always has complete companions; on any exception nothing is replaced.
    Call :func:`check_output` before, to validate the path and refuse overwriting.
    """
    paths = sidecar_paths(path)
    if paths["recording"].suffix.lower() not in LAYOUTS:
        raise InputError(paths["recording"], f"unsupported recording extension {paths['recording'].suffix!r} "
                                             "(use .mov or .mkv)")
    meta = {"intrinsics": intr.to_json(), "depth_unit_m": str(DEPTH_UNIT_M), "generator": generator}
    meta.update(extra_metadata or {})
    with contextlib.ExitStack() as stack:
        rec_tmp = stack.enter_context(_atomic(paths["recording"]))
        json_tmp = stack.enter_context(_atomic(paths["intrinsics"]))
        gt_tmp = stack.enter_context(_atomic(paths["gt"])) if gt_frames is not None else None
        rec = RecordingWriter(rec_tmp, paths["recording"].suffix, intr, fps, meta)
        gt = GroundTruthWriter(gt_tmp, gt_frames, intr, {"generator": generator, **(gt_attrs or {})}) \
            if gt_tmp is not None else None
        try:
            yield rec, gt
        except BaseException:
            with contextlib.suppress(Exception):
                rec.close()
            if gt is not None:
                with contextlib.suppress(Exception):
                    gt.close(0)
            raise
        rec.close()
        if gt is not None:
            gt.close(rec.n)
        json_tmp.write_text(intr.to_json() + "\n")
        # mkstemp creates 0600 files; a recording should get the user's normal permissions.
        mode = 0o666 & ~_umask()
        for tmp in (rec_tmp, json_tmp, gt_tmp):
            if tmp is not None:
                os.chmod(tmp, mode)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def encode_depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """float32 metres (NaN invalid) to the stored uint16 millimetres (0 invalid)."""
    return depth_to_uint16(depth_m, DEPTH_UNIT_M)


def exit_cleanly_on_sigterm() -> None:
    """Turn SIGTERM into SystemExit(143) so the temporary files of an interrupted write are removed."""
    import signal
    import sys

    def _handler(signum, frame):  # noqa: ARG001 - signal handler signature
        sys.exit(128 + signum)

    signal.signal(signal.SIGTERM, _handler)


def generator_string(scene: str, seed: int, n_frames: int) -> str:
    """The ``generator`` metadata of a synthetic recording (parsed by tools/make_sample.py)."""
    from glovelabel import __version__

    return f"glovelabel synth {__version__} scene={scene} seed={seed} frames={n_frames}"


def synthesize(out: str | os.PathLike, n_frames: int, seed: int, scene: str = "easy", *, force: bool = False,
               progress: bool = True, intr: Intrinsics | None = None, jobs: int = 1, stress: str = "") -> dict:
    """Render a synthetic recording ``out`` (.mov/.mkv) with ``.gt.h5`` and ``.intrinsics.json``.

    ``intr`` defaults to 640x480 (``scene.DEFAULT_INTRINSICS``). ``jobs`` > 1 renders frames in
    that many worker processes (the output is identical: every frame has its own random
    stream). ``stress``: ``key=value,...`` overrides of the preset's stress conditions
    (:func:`glovelabel.synth.stress.parse_stress`). Returns a summary dict (paths, frames, per-hand visible fractions, seconds).
    Raises InputError / ConfigError for bad input before anything is written.
    """
    import time

    from glovelabel.errors import ConfigError
    from dataclasses import replace

    from glovelabel.synth.scene import DEFAULT_INTRINSICS, FPS, PRESETS, SyntheticSequence
    from glovelabel.synth.stress import parse_stress

    if n_frames < 1:
        raise ConfigError(f"--frames must be at least 1, got {n_frames}")
    if scene not in PRESETS:
        raise ConfigError(f"unknown --scene {scene!r} (choose from: {', '.join(PRESETS)})")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    if not 1 <= jobs <= 64:
        raise ConfigError(f"--jobs must be in 1..64, got {jobs}")
    preset = PRESETS[scene]
    if stress:
        try:
            preset = replace(preset, stress=parse_stress(stress, preset.stress))
        except ValueError as e:
            raise ConfigError(str(e)) from None
    paths = check_output(out, force)
    intr = intr or DEFAULT_INTRINSICS
    seq = SyntheticSequence(preset, seed, n_frames, intr, FPS)
    gen = generator_string(scene, seed, n_frames) + (f" stress={stress}" if stress else "")
    vis = {"left": 0, "right": 0}
    t0 = time.perf_counter()
    with create_recording(paths["recording"], intr, FPS, gen, gt_frames=n_frames, gt_attrs=_gt_attrs(seq)) as (rec, gt):
        with _progress(progress) as bar:
            task = bar.add_task(f"synth {paths['recording'].name}", total=n_frames)
            for f in _frames(seq, jobs):
                rec.write(f.color, encode_depth_mm(f.depth))
                gt.write(f.index, f.labels, f.joints, f.visible, f.timestamp, f.glove_hsv, f.light)
                for s in vis:
                    vis[s] += int(f.visible[s])
                bar.advance(task)
    secs = time.perf_counter() - t0
    return {"recording": str(paths["recording"]), "gt": str(paths["gt"]), "intrinsics": str(paths["intrinsics"]),
            "frames": n_frames, "scene": scene, "seed": seed, "generator": gen, "seconds": secs,
            "frames_per_s": n_frames / secs if secs > 0 else float("inf"),
            "visible_fraction": {s: v / n_frames for s, v in vis.items()}}


_WORKER_SEQ = None


def _init_worker(preset, seed: int, n_frames: int, intr: Intrinsics, fps: int) -> None:
    global _WORKER_SEQ
    from glovelabel.synth.scene import SyntheticSequence

    _WORKER_SEQ = SyntheticSequence(preset, seed, n_frames, intr, fps)


def _render_in_worker(i: int):
    return _WORKER_SEQ.frame(i)


def _frames(seq, jobs: int):
    """Frames of ``seq`` in order, rendered here (jobs == 1) or in ``jobs`` processes."""
    if jobs <= 1:
        yield from seq
        return
    import multiprocessing as mp
    from collections import deque
    from concurrent.futures import ProcessPoolExecutor

    # spawn, not fork: the parent holds open PyAV/HDF5 handles and maybe threads.
    ex = ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                             initargs=(seq.preset, seq.seed, seq.n_frames, seq.intr, seq.fps))
    try:
        pending: deque = deque()
        nxt = 0
        while nxt < seq.n_frames or pending:
            # A bounded window keeps memory flat and the output in frame order.
            while nxt < seq.n_frames and len(pending) < 2 * jobs:
                pending.append(ex.submit(_render_in_worker, nxt))
                nxt += 1
            yield pending.popleft().result()
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def _gt_attrs(seq) -> dict:
    from glovelabel import __version__

    return {"version": __version__, **seq.attrs()}


def _progress(enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    disable=not enabled, transient=False)
