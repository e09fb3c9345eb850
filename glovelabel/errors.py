"""The small exception hierarchy shared by glovelabel and hpe_train.

Every error a user can cause derives from :class:`GloveLabelError`; the CLIs print its
message on one line and exit with code 2, without a traceback.
"""

from __future__ import annotations

import os


class GloveLabelError(Exception):
    """Base class: a problem the user can fix (bad input, bad arguments)."""


class InputError(GloveLabelError):
    """A file or argument is missing, unreadable or malformed.

    ``InputError(path, "what is wrong")`` renders as ``"path: what is wrong"``.
    """

    def __init__(self, path: str | os.PathLike | None, message: str):
        self.path = None if path is None else os.fspath(path)
        self.message = message
        super().__init__(message if self.path is None else f"{self.path}: {message}")


class RecordingError(InputError):
    """A recording cannot be read (not a recording, no depth stream, truncated, ...)."""


class ShardError(InputError):
    """An HDF5 shard is missing, incomplete, of the wrong schema or corrupt."""


class ConfigError(GloveLabelError):
    """Options that contradict each other or are out of range."""


class TrainingError(GloveLabelError):
    """Training cannot proceed (no data, NaN loss, mismatched resolution, ...)."""
