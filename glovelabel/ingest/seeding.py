"""The colour model an ingest run labels with: from a file, GrabCut rectangles, or proposed
automatically from a few frames spread over the first seconds."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import numpy as np

from glovelabel.colour import ColourModel, propose_model, seed_from_rectangles
from glovelabel.errors import ConfigError, RecordingError
from glovelabel.ingest.options import SeedSpec
from glovelabel.label import LabelParams
from glovelabel.readers import Frame, Recording


def check_frame(path: Path, fr: Frame) -> None:
    """RecordingError unless the frame's colour (RGB, or I420 planes only) is on its depth's grid."""
    if fr.color is None:  # I420 planes only (read with ReadOptions(rgb=False))
        i420 = fr.color_i420
        h, w = i420.shape[0] * 2 // 3, i420.shape[1]
        if (h, w) != fr.shape:
            raise RecordingError(path, f"frame {fr.index}: colour {(h, w)} and depth {fr.shape} "
                                       "are not on the same pixel grid")
        return
    if fr.color.ndim != 3 or fr.color.shape[2] != 3 or fr.color.shape[:2] != fr.shape:
        raise RecordingError(path, f"frame {fr.index}: colour {fr.color.shape} and depth {fr.shape} "
                                   "are not on the same pixel grid")


#: The automatic proposal samples its frames over this many source frames (5 s at 30 fps),
#: so moving gloves can be told from static coloured clutter and a glove that enters the
#: view late is still seen.
PROPOSAL_SPAN = 150


def proposal_indices(rec, start: int, n: int) -> tuple[int, ...]:
    """The ``n`` source frames the automatic proposal reads: every ``PROPOSAL_SPAN // n``-th
    from ``start``; or, for inter-coded colour with at least ``n`` keyframes in the first
    ``2 * PROPOSAL_SPAN`` frames, ``n`` of those keyframes spread evenly (each decodes on its
    own: ~8 frame decodes instead of ~130 on a 1 s GOP)."""
    step = max(1, PROPOSAL_SPAN // n)
    regular = tuple(range(start, start + step * n, step))
    keys = rec.keyframe_indices(start, start + 2 * PROPOSAL_SPAN)
    if keys is None or len(keys) < n:
        return regular
    if n == 1:
        return (keys[0],)
    return tuple(keys[round(i * (len(keys) - 1) / (n - 1))] for i in range(n))


def build_model(path: Path, rec: Recording, seed: SeedSpec, params: LabelParams, log: Callable[[str], None],
                start: int = 0) -> ColourModel:
    """Colour model from --model, from GrabCut rectangles on the seed frames, or proposed
    automatically from ``seed.proposal.frames`` frames over the first seconds after ``start``
    (:func:`proposal_indices`)."""
    if seed.model_file:
        model = ColourModel.load(seed.model_file)
        return model.swapped() if seed.swap else model
    frames_idx = seed.seed_frames if seed.left_rect is not None else \
        proposal_indices(rec, start, seed.proposal.frames)
    frames = rec.frames_at(frames_idx)
    if not frames:
        raise RecordingError(path, f"no frames decoded at seed frame indices {list(frames_idx)}")
    for fr in frames:
        check_frame(path, fr)
    valid = [np.count_nonzero((fr.depth >= params.depth_min_m) & (fr.depth <= params.depth_max_m))
             for fr in frames]
    if max(valid) == 0:
        raise RecordingError(path, f"no valid depth in R_D=[{params.depth_min_m}, {params.depth_max_m}] m in "
                                   f"frames {[fr.index for fr in frames]} (depth all invalid, or wrong --depth-scale?)")
    prov = {"recording": path.name, "seed_frames": [fr.index for fr in frames]}
    if seed.left_rect is not None:
        h, w = frames[0].color.shape[:2]
        for name, (x, y, _rw, _rh) in (("--left", seed.left_rect), ("--right", seed.right_rect)):
            if x >= w or y >= h:
                raise ConfigError(f"{name} rectangle starts outside the {w}x{h} colour image")
        n = len(frames)
        model = seed_from_rectangles([f.color for f in frames], [seed.left_rect] * n, [seed.right_rect] * n,
                                     [f.depth for f in frames], depth_min_m=params.depth_min_m,
                                     depth_max_m=params.depth_max_m, provenance=prov)
        model = model.swapped() if seed.swap else model
    else:
        model = propose_model([f.color for f in frames], [f.depth for f in frames], params=seed.proposal,
                              left_hue=seed.left_hue, swap=seed.swap, source=path,
                              depth_min_m=params.depth_min_m, depth_max_m=params.depth_max_m,
                              focal_px=(rec.intrinsics.fx, rec.intrinsics.fy))
        model = dataclasses.replace(model, provenance={**model.provenance, **prov})
        log(f"auto colour model: LEFT hue {model.provenance['hues']['left']:.0f}, RIGHT hue "
            f"{model.provenance['hues']['right']:.0f} ({model.provenance['left_right_rule']})")
    return model


def describe_model(model: ColourModel) -> str:
    """One line per glove: the HSV box in OpenCV units."""
    def r(x):
        return f"H {x.h_lo}..{x.h_hi}{' (wraps)' if x.wraps else ''}  S {x.s_lo}..{x.s_hi}  V {x.v_lo}..{x.v_hi}"
    return f"LEFT  (label 1): {r(model.left)}\nRIGHT (label 2): {r(model.right)}"
