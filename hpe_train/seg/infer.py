"""Moved: the HandSeg predictor lives in :mod:`hpe_train.infer.seg` (runtime code, no training
imports). This name stays so existing callers keep working."""

from hpe_train.infer.seg import POSTPROCESS, HandSegPredictor

__all__ = ["HandSegPredictor", "POSTPROCESS"]
