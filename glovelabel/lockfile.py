"""One writer per output: a lock file holding the holder's pid, host and purpose.

    with OutputLock(out_dir / ".glovelabel.lock", "ingest take1.mov"):
        ...  # nobody else who asks for this lock gets it meanwhile

The lock is an exclusive ``flock`` on the lock file, held for as long as the holder runs: the
kernel drops it when the process dies however it dies (``kill -9`` included), so a lock file
left behind by a dead writer is stale by construction and simply taken over (``took_over``
then names the dead holder). The file's content (pid, host, purpose, start time) is only for
the message a refused writer gets. The file is removed on release; a writer that locked a
file which was removed meanwhile notices (another inode under the name) and tries again.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from glovelabel.errors import InputError


class LockedError(InputError):
    """The output is locked by another live writer (the message names it)."""


@dataclass(frozen=True)
class Holder:
    """Who holds a lock: process id, host name, what it is doing, since when (Unix seconds)."""

    pid: int
    host: str
    purpose: str
    since: float

    def describe(self) -> str:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.since))
        return f"{self.purpose or 'a writer'} (pid {self.pid} on {self.host}, since {when})"


def read_holder(path: str | os.PathLike) -> Holder | None:
    """The holder recorded in lock file ``path``; None if there is none or it is unreadable
    (a holder killed between creating and writing the file leaves it empty)."""
    try:
        d = json.loads(Path(path).read_text())
        return Holder(int(d["pid"]), str(d["host"]), str(d.get("purpose", "")), float(d.get("since", 0)))
    except (OSError, ValueError, KeyError, TypeError):
        return None


class OutputLock:
    """Context manager: hold lock file ``path`` for ``purpose`` (shown to whoever is refused)."""

    def __init__(self, path: str | os.PathLike, purpose: str):
        self.path = Path(path)
        self.purpose = purpose
        self.took_over: Holder | None = None  #: the dead holder whose lock file was reused
        self._fd: int | None = None

    def acquire(self) -> "OutputLock":
        """Take the lock or raise :class:`LockedError` naming the holder."""
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise InputError(self.path.parent, f"cannot create a lock file here ({_reason(e)})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise LockedError(self.path.parent, _refusal(read_holder(self.path), self.path)) from None
            if _same_file(fd, self.path):
                break
            os.close(fd)  # the holder released (and removed) it between our open and flock
        self.took_over = read_holder(self.path)
        data = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "purpose": self.purpose,
                           "since": time.time()}).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Remove the lock file and drop the lock, if this object holds it."""
        if self._fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        os.close(self._fd)  # closing drops the flock
        self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _same_file(fd: int, path: Path) -> bool:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return False
    fst = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (fst.st_dev, fst.st_ino)


def _refusal(holder: Holder | None, path: Path) -> str:
    who = holder.describe() if holder else "another process"
    return f"in use by {who} (lock file {path.name}); wait for it to finish"


def _reason(e: OSError) -> str:
    return {errno.EACCES: "permission denied", errno.EROFS: "read-only file system",
            errno.ENOSPC: "no space left on the device"}.get(e.errno, e.strerror or str(e))
