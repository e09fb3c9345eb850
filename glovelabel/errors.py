"""The small exception hierarchy shared by glovelabel and hpe_train.

Every error a user can cause derives from :class:`GloveLabelError`; the CLIs print its
message on one line and exit with code 2, without a traceback.
"""

from __future__ import annotations

import errno
import os
import re


class GloveLabelError(Exception):
    """Base class: a problem the user can fix (bad input, bad arguments)."""

    def __init__(self, *args):
        if len(args) == 1 and isinstance(args[0], str):
            args = (worker_message(args[0]),)
        super().__init__(*args)


def worker_message(text: str) -> str:
    """The error's own line from a message that carries a whole traceback (what torch's
    DataLoader gives when it re-raises a worker's error in the main process: ``Caught ShardError
    in DataLoader worker process 0. Original Traceback ...``); other text unchanged."""
    if "Original Traceback" not in text:
        return text
    last = [ln for ln in text.splitlines() if ln.strip()][-1]
    return re.sub(r"^[\w.]+(Error|Exception): ", "", last.strip())


class InputError(GloveLabelError):
    """A file or argument is missing, unreadable or malformed.

    ``InputError(path, "what is wrong")`` renders as ``"path: what is wrong"``.
    """

    def __init__(self, path: str | os.PathLike | None, message: str | None = None):
        if message is None:  # one argument: the whole message (a DataLoader worker's error re-raised)
            path, message = None, worker_message(str(path))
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


#: short reasons for the OS errors a user meets when writing (what the one-line message says)
_ERRNO_REASONS = {
    errno.EACCES: "permission denied", errno.EPERM: "operation not permitted", errno.EROFS: "read-only file system",
    errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
    errno.ENOTDIR: "a path component is not a directory", errno.EISDIR: "is a directory",
    errno.ENOENT: "no such file or directory", errno.EEXIST: "already exists", errno.EIO: "input/output error",
    errno.ENAMETOOLONG: "file name too long",
}


def os_error_reason(e: OSError) -> str:
    """A short reason for an OS error, also for HDF5's (h5py raises OSError with errno None
    and the C errno inside the message text, ``errno = 28``)."""
    code = e.errno
    if code is None:
        m = re.search(r"errno = (\d+)", str(e))
        code = int(m.group(1)) if m else None
    if code in _ERRNO_REASONS:
        return _ERRNO_REASONS[code]
    text = " ".join(str(e.strerror or e).split())
    return text[:160] or type(e).__name__


def os_error_message(e: OSError, path: str | os.PathLike | None = None) -> str:
    """``"<file>: <reason>"`` for an OS error (the file the error names, else ``path``)."""
    where = e.filename if e.filename is not None else path
    reason = os_error_reason(e)
    return reason if where is None else f"{os.fspath(where)}: {reason}"
