"""The checkpoint file: reading and checking it, and rebuilding its model for one task.

Runtime code (evaluation, export, the coming ``hpe_train.infer``) loads models through here,
without the training engine. :func:`hpe_train.engine.save_checkpoint` writes the files and
:func:`hpe_train.engine.load_checkpoint` (resume) reads them through :func:`read_checkpoint`.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from glovelabel.errors import TrainingError

CHECKPOINT_FORMAT = "hpe_train.checkpoint"
CHECKPOINT_VERSION = 1
#: What each task is called in messages.
TASK_NAMES = {"seg": "segmentation (HandSeg)", "pose": "pose"}


def read_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """The payload dict of checkpoint ``path``. Raises TrainingError naming the file when it is
    missing, not a readable checkpoint, or of a newer format version."""
    path = Path(path)
    if not path.is_file():
        raise TrainingError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # pickle / zip errors of many kinds: all mean "not a readable checkpoint"
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        # torch's weights-only message puts the useful line ("Unsupported global ...") in the middle.
        detail = next((ln for ln in lines if "error:" in ln.lower()), lines[-1] if lines else "no detail")
        raise TrainingError(f"{path}: not a readable hpe_train checkpoint ({type(e).__name__}: "
                            f"{detail[:200]})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise TrainingError(f"{path}: not an hpe_train checkpoint (no '{CHECKPOINT_FORMAT}' format tag)")
    if int(payload.get("format_version", 0)) > CHECKPOINT_VERSION:
        raise TrainingError(f"{path}: checkpoint format version {payload['format_version']} is newer than "
                            f"this tool supports ({CHECKPOINT_VERSION}); upgrade hpe_train")
    return payload


def checkpoint_task(path: str | os.PathLike, payload: dict) -> str:
    """The task ("seg" or "pose") of the model a checkpoint's config names."""
    from hpe_train.models.registry import get_entry

    name = (payload.get("config") or {}).get("model")
    if not name:
        raise TrainingError(f"{path}: checkpoint config names no model")
    try:
        return get_entry(name).task
    except Exception:  # ConfigError: a model this version does not know
        raise TrainingError(f"{path}: checkpoint is for model {name!r}, which this version does not know") from None


def dequantize(state: dict, scales: dict) -> dict:
    """A model state with every int8 tensor named in ``scales`` back in float32: ``q * scale``
    per output channel (dim 0), the inverse of the shipped int8 form (hpe_train.infer.weights)."""
    out = dict(state)
    for k, scale in scales.items():
        q = state[k]
        out[k] = q.float() * scale.float().reshape(-1, *([1] * (q.dim() - 1)))
    return out


def load_model(path: str | os.PathLike, task: str, device: torch.device | str = "cpu"):
    """Rebuild the model checkpoint ``path`` was trained as, load its weights, eval mode;
    returns (model, payload). ``task`` ("seg" or "pose") is what the caller needs: a
    checkpoint of the other task is refused with one line saying which it is."""
    import hpe_train.models  # noqa: F401  (fills the registry)
    from hpe_train.models.registry import create_model

    payload = read_checkpoint(path)
    got = checkpoint_task(path, payload)
    name = payload["config"]["model"]
    if got != task:
        raise TrainingError(f"{path}: a {TASK_NAMES.get(got, got)} checkpoint ({name}), not a "
                            f"{TASK_NAMES.get(task, task)} one")
    model = create_model(name)
    try:
        model.load_state_dict(dequantize(payload["model_state"], payload.get("quant_scales") or {}))
    except (RuntimeError, KeyError) as e:
        raise TrainingError(f"{path}: weights do not fit {name}: {' '.join(str(e).split())[:200]}") from None
    return model.to(device).eval(), payload
