"""The full-resolution picture, a bonus where the terminal speaks a graphics protocol (Kitty's
TGP or Sixel, through textual-image); the half-block frame view never depends on it.

textual-image asks the terminal what it supports when it is imported, which only works before
Textual takes the terminal over: the CLI calls :func:`probe` before starting the app, tests and
benchmarks never do (no protocol then; the key says so).
"""

from __future__ import annotations

import sys

_PROTOCOL: str | None = None


def probe() -> str | None:
    """Ask the terminal (once): ``"sixel"``, ``"tgp"`` or None (no graphics protocol, or stdout is
    not a terminal)."""
    global _PROTOCOL
    if _PROTOCOL is None and sys.__stdout__ is not None and sys.__stdout__.isatty():
        from textual_image.renderable import Image, SixelImage, TGPImage

        _PROTOCOL = "sixel" if Image is SixelImage else "tgp" if Image is TGPImage else ""
    return _PROTOCOL or None


def protocol() -> str | None:
    """What :func:`probe` found (None before it ran)."""
    return _PROTOCOL or None


def image_widget(rgb):
    """A textual-image widget showing ``rgb`` (HxWx3 uint8) at full resolution."""
    from PIL import Image as PILImage
    from textual_image.widget import Image

    return Image(PILImage.fromarray(rgb))
