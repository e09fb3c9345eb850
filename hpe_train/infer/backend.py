"""Where a network runs: PyTorch eager or ONNX Runtime, behind one call.

``Runner(model, example, backend, threads)`` takes an eval-mode ``nn.Module`` and an example
input; ``runner(x)`` maps a float32 numpy batch to a dict of float32 numpy outputs. The ONNX
path exports the model in memory with ``torch.onnx.export`` (the TorchScript-based exporter,
``dynamo=False``, opset 17, as ``hpe_train.seg.export`` does) and runs it in an
``onnxruntime.InferenceSession``: nothing is written to disk, nothing is downloaded.
"""

from __future__ import annotations

import io

import numpy as np
import torch

from glovelabel.errors import ConfigError

BACKENDS = ("torch", "onnx")


class _DictOut(torch.nn.Module):
    """Wraps a model whose forward returns a tensor or a dict so ONNX sees a fixed tuple."""

    def __init__(self, model: torch.nn.Module, keys: tuple[str, ...] | None):
        super().__init__()
        self.model, self.keys = model, keys

    def forward(self, x):
        out = self.model(x)
        return out if self.keys is None else tuple(out[k] for k in self.keys)


class Runner:
    """Run ``model`` on numpy batches with ``backend`` ("torch" or "onnx"); ``outputs`` names the
    dict keys to keep (None: the model returns one tensor, kept as key "out")."""

    def __init__(self, model: torch.nn.Module, example: np.ndarray, backend: str = "torch", threads: int = 0,
                 outputs: tuple[str, ...] | None = None):
        if backend not in BACKENDS:
            raise ConfigError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.backend, self.outputs = backend, outputs
        self.model = model.eval()
        self.names = outputs or ("out",)
        if backend == "onnx":
            self._session = _onnx_session(_DictOut(self.model, outputs), example, self.names, threads)

    @torch.inference_mode()
    def _torch(self, x: np.ndarray) -> dict:
        out = self.model(torch.from_numpy(np.ascontiguousarray(x, np.float32)))
        if self.outputs is None:
            return {"out": out.float().numpy()}
        return {k: out[k].float().numpy() for k in self.outputs}

    def __call__(self, x: np.ndarray) -> dict:
        """Outputs for the float32 batch ``x`` (N, C, H, W)."""
        if self.backend == "torch":
            return self._torch(x)
        res = self._session.run(list(self.names), {"input": np.ascontiguousarray(x, np.float32)})
        return dict(zip(self.names, res, strict=True))


def _onnx_session(module: torch.nn.Module, example: np.ndarray, names: tuple[str, ...], threads: int):
    try:
        import onnxruntime as ort
    except ImportError:  # declared in pyproject.toml; a stripped install may still lack it
        raise ConfigError("--backend onnx needs onnxruntime (pip install onnxruntime)") from None
    buf = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(module, (torch.from_numpy(np.ascontiguousarray(example, np.float32)),), buf,
                          input_names=["input"], output_names=list(names), opset_version=17,
                          dynamic_axes={"input": {0: "batch"}, **{n: {0: "batch"} for n in names}}, dynamo=False)
    opts = ort.SessionOptions()
    if threads > 0:
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
    return ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])
