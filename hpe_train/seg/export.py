"""Export a trained HandSeg checkpoint to TorchScript or ONNX for deployment.

The exported graph takes ``depth`` (N, 1, H, W) float32 normalised by eq. (1) at the training
size (320x240 by default; N is dynamic) and returns ``logits`` (N, 3, H, W); label = argmax.
The ONNX file's metadata records the model name, input size, depth range and tool version.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from glovelabel.atomic import atomic_path
from glovelabel.errors import ConfigError, InputError, TrainingError
from hpe_train import __version__
from hpe_train.seg.evaluate import load_model

FORMATS = ("torchscript", "onnx")


def export(checkpoint: str | Path, out: str | Path, fmt: str, *, force: bool = False, opset: int = 17,
           verify: bool = True) -> dict:
    """Write the checkpoint's model to ``out`` as ``fmt``; with ``verify`` run the exported file
    (TorchScript in torch, ONNX in onnxruntime) on a random input and return the largest
    absolute difference from PyTorch's logits."""
    if fmt not in FORMATS:
        raise ConfigError(f"unknown export format {fmt!r}; choose {' or '.join(FORMATS)}")
    out = Path(out)
    if out.exists() and not force:
        raise InputError(out, "already exists; pass --force to overwrite it")
    model, payload = load_model(checkpoint, "cpu")
    w, h = payload["config"]["size"]
    example = torch.randn(2, 1, h, w)
    meta = {"model": payload["config"]["model"], "input_size_wh": f"{w}x{h}",
            "depth_range_m": ",".join(str(v) for v in payload["config"]["depth_range_m"]),
            "normalisation": "thesis eq. (1): (d - dmin)/(dmax - dmin) in range, -1 outside or NaN",
            "labels": "0 background, 1 left hand, 2 right hand", "tool_version": __version__,
            "epoch": str(payload.get("epoch"))}
    with torch.no_grad():
        ref = model(example).numpy()
    suffix = ".pt" if fmt == "torchscript" else ".onnx"
    with atomic_path(out, suffix=suffix) as tmp:
        if fmt == "torchscript":
            with torch.no_grad():
                traced = torch.jit.trace(model, example)
            torch.jit.save(traced, str(tmp), _extra_files={"meta.json": repr(meta)})
        else:
            _export_onnx(model, example, tmp, opset, meta)
    result = {"path": str(out), "format": fmt, **meta}
    if verify:
        got = run_exported(out, fmt, example.numpy())
        result["max_abs_diff"] = float(np.abs(got - ref).max())
        if not result["max_abs_diff"] < 1e-3:
            raise TrainingError(f"{out}: exported model disagrees with PyTorch (max |diff| {result['max_abs_diff']:.2e})")
    return result


def _export_onnx(model, example, path: Path, opset: int, meta: dict) -> None:
    import onnx

    # The TorchScript-based exporter (dynamo=False) needs no onnxscript and handles every op here.
    torch.onnx.export(model, (example,), str(path), input_names=["depth"], output_names=["logits"],
                      dynamic_axes={"depth": {0: "batch"}, "logits": {0: "batch"}}, opset_version=opset,
                      dynamo=False)
    m = onnx.load(str(path))
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(m)
    onnx.save(m, str(path))


def run_exported(path: str | Path, fmt: str, x: np.ndarray) -> np.ndarray:
    """Logits of the exported model at ``path`` for input ``x`` (N, 1, H, W) float32."""
    if fmt == "torchscript":
        m = torch.jit.load(str(path))
        with torch.no_grad():
            return m(torch.from_numpy(x)).numpy()
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return sess.run(["logits"], {"depth": x.astype(np.float32)})[0]
