"""Durability of a shard being written: a background ``fdatasync`` while frames still come, and
the folder fsync that makes the final rename itself durable."""

from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path

#: False where a background sync is not available (no ``os.fdatasync``, e.g. macOS, Windows)
BACKGROUND_SYNC = hasattr(os, "fdatasync")


class Flusher:
    """Makes a file's written data durable on a background thread while it is still being
    written: :meth:`request` asks for an ``fdatasync`` of ``fd`` (requests made while one runs
    are merged into the next). The writer's final fsync then has only the last few MB and the
    closing metadata left, instead of the whole shard at a time when nothing else of the run
    overlaps it (figures: docs/adr/0002-shard-format.md)."""

    def __init__(self, fd: int):
        self.fd = fd
        self._wake = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="shard-flush", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wake.set()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stop:
                return
            with contextlib.suppress(OSError):  # the final fsync reports real I/O errors
                os.fdatasync(self.fd)

    def stop(self) -> None:
        """Wait for a sync in progress, end the thread and close ``fd``."""
        self._stop = True
        self._wake.set()
        self._thread.join()
        with contextlib.suppress(OSError):
            os.close(self.fd)


def fsync_dir(directory: Path) -> None:
    """fsync a folder, so that a rename inside it survives a power cut: after one, the shard has
    its final name or none."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
