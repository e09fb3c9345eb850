"""Model registry: names such as ``handseg-8`` or ``crossinfomobilenet-640`` map to builders.

Each entry records the default input shape (C, H, W) so ``hpe-train profile`` and the tests
can build, count and run every registered model without knowing its family.

The family modules (handseg, crossinfonet, crossinfomobilenet) call :func:`register_model`
when imported, and the package ``hpe_train.models`` imports them all; Python runs the package
``__init__`` before any of its submodules, so importing this module fills the registry too.
This module imports nothing of the package (no import circle).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from glovelabel.errors import ConfigError


@dataclass(frozen=True)
class ModelEntry:
    name: str
    builder: Callable[..., "object"]
    input_shape: tuple[int, int, int]  # (C, H, W) the model is profiled at
    task: str  # "seg" or "pose"
    kwargs: dict = field(default_factory=dict)
    description: str = ""


_REGISTRY: dict[str, ModelEntry] = {}


def register_model(name: str, builder: Callable, input_shape: tuple[int, int, int], task: str,
                   description: str = "", **kwargs) -> None:
    """Register ``builder(**kwargs)`` under ``name``."""
    if name in _REGISTRY:
        raise ValueError(f"model {name!r} registered twice")
    _REGISTRY[name] = ModelEntry(name, builder, tuple(input_shape), task, dict(kwargs), description)


def list_models(task: str | None = None) -> list[str]:
    """Registered names (optionally only those of ``task``), in registration order."""
    return [n for n, e in _REGISTRY.items() if task is None or e.task == task]


def get_entry(name: str) -> ModelEntry:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ConfigError(f"unknown model {name!r}; known: {', '.join(_REGISTRY)}") from None


def create_model(name: str, **overrides):
    """Build the registered model ``name`` (an ``nn.Module``); ``overrides`` update its kwargs."""
    entry = get_entry(name)
    return entry.builder(**{**entry.kwargs, **overrides})
