"""One shard under review: its lock, its journal and the review state on top of the shard.

:class:`ShardState` reads the shard, replays its journal (:mod:`.journal`) and answers "what
are frame i's labels / status / reason now". Every change goes to the journal first (fsync'd),
then into memory; :meth:`ShardState.merge` writes the shard anew with the changes
(:func:`glovelabel.shards.rewrite_shard`: atomic replace) and empties the journal. No Textual.
"""

from __future__ import annotations

import os
import threading
import time
from collections import OrderedDict
from pathlib import Path
from typing import Callable

import numpy as np

from glovelabel.errors import ShardError
from glovelabel.lockfile import Holder, OutputLock
from glovelabel.review.journal import (
    Journal,
    Replay,
    colour_model_record,
    cursor_record,
    journal_path,
    labels_record,
    status_record,
)
from glovelabel.shards import (
    ReviewChanges,
    Shard,
    Status,
    read_auto_labels,
    read_review_extras,
    rewrite_shard,
)
from glovelabel.shards.edit import DEFAULT_REASONS

LOCK_SUFFIX = ".review.lock"
_CACHE_FRAMES = 24  # decoded frames kept (colour + depth of 640x480: ~1.5 MB each)


class ReadOnlyError(ShardError):
    """An edit was asked of a shard opened read-only."""


def lock_path(shard_path: str | os.PathLike) -> Path:
    p = Path(shard_path)
    return p.with_name(p.name + LOCK_SUFFIX)


def writable(path: Path) -> bool:
    """Whether a review can be saved: the shard and its folder (journal, lock, the rewritten
    shard's temporary file) are writable, and the shard's owner has not taken its write bit
    away (``chmod a-w``: root could still write it, but a file made read-only stays so)."""
    return os.access(path, os.W_OK) and os.access(path.parent, os.W_OK) and bool(path.stat().st_mode & 0o200)


class ShardState:
    """The review state of one shard (``path``); ``read_only`` forces read-only, which is also
    chosen when the shard or its folder is not writable (``read_only_reason`` says why).

    Raises ShardError (wrong schema, version, missing file, bad journal) and
    :class:`glovelabel.lockfile.LockedError` (another reviewer holds it, named in the message).
    """

    def __init__(self, path: str | os.PathLike, read_only: bool = False, fsync: bool = True,
                 reasons: dict[int, str] | None = None):
        self.path = Path(path)
        self.shard = Shard(self.path, "r")  # ShardError names the file on any problem
        self.read_only_reason = "opened with --read-only" if read_only else \
            ("" if writable(self.path) else "the shard or its folder is not writable")
        self.reasons = dict(reasons or DEFAULT_REASONS)
        self.lock: OutputLock | None = None
        self.took_over: Holder | None = None
        if not self.read_only:
            self.lock = OutputLock(lock_path(self.path), f"glovelabel review {self.path.name}").acquire()
            self.took_over = self.lock.took_over
        m = self.shard.meta
        identity = {"shard": self.path.name, "recording_id": m.recording_id, "segment_index": m.segment_index,
                    "n_frames": self.shard.n_frames, "height": self.shard.height, "width": self.shard.width}
        self.journal = Journal(journal_path(self.path), identity, (self.shard.height, self.shard.width), fsync)
        self._io_lock = threading.RLock()
        try:
            self._load()
        except BaseException:
            self.close(merge=False)
            raise

    def _load(self) -> None:
        self.stored_status = self.shard.status
        extras = read_review_extras(self.path)
        self.stored_reason, self.auto_kept = extras.reason, extras.auto_kept
        self.status = self.stored_status.copy()
        self.reason = self.stored_reason.copy()
        rep = self.journal.replay() if not self.read_only else self._replay_read_only()
        self.labels_over: dict[int, np.ndarray] = dict(rep.labels)
        self.auto_over: set[int] = set(rep.auto)
        self.reason_over: dict[int, int] = dict(rep.reason)
        self.status_over: dict[int, int] = dict(rep.status)
        for i, s in rep.status.items():
            self.status[i] = s
        for i, r in rep.reason.items():
            self.reason[i] = r
        self.cursor, self.cursor_time = rep.cursor, rep.cursor_time
        self.colour_model: dict | None = rep.colour_model
        self.replayed = rep.n_records
        self.dropped_tail = rep.dropped_tail
        self._cache: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()
        self._cache_lock = threading.Lock()

    def _replay_read_only(self) -> Replay:
        # a read-only viewer shows what the journal holds but never cuts the file
        if not self.journal.path.exists() or not os.access(self.journal.path, os.W_OK):
            return Replay() if not self.journal.path.exists() else self._replay_copy()
        return self._replay_copy()

    def _replay_copy(self) -> Replay:
        import shutil
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d) / self.journal.path.name
            shutil.copyfile(self.journal.path, tmp)
            return Journal(tmp, self.journal.identity, self.journal.shape).replay()

    @property
    def read_only(self) -> bool:
        return bool(self.read_only_reason)

    @property
    def n_frames(self) -> int:
        return self.shard.n_frames

    @property
    def pending(self) -> int:
        """Frames with changes not yet merged into the shard file (they are in the journal)."""
        return len(set(self.labels_over) | set(self.status_over) | set(self.reason_over))

    # -- reading ------------------------------------------------------------------------------
    def _cached(self, kind: str, i: int, load: Callable[[int], np.ndarray]) -> np.ndarray:
        key = (kind, i)
        with self._cache_lock:  # the app prefetches the next frame on a thread
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        with self._io_lock:  # one reader of the file at a time; merge() waits for it
            v = load(i)
        with self._cache_lock:
            self._cache[key] = v
            if len(self._cache) > _CACHE_FRAMES * 3:
                self._cache.popitem(last=False)
        return v

    def colour(self, i: int) -> np.ndarray | None:
        """Frame ``i``'s colour (HxWx3 uint8 RGB), None for a shard without colour."""
        return self._cached("rgb", i, self.shard.color) if self.shard.has_color else None

    def depth(self, i: int) -> np.ndarray:
        """Frame ``i``'s depth, HxW float32 metres, NaN invalid."""
        return self._cached("depth", i, self.shard.depth)

    def stored_labels(self, i: int) -> np.ndarray:
        """Frame ``i``'s labels in the shard file (before this session's unmerged edits)."""
        return self._cached("labels", i, self.shard.labels)

    def labels(self, i: int) -> np.ndarray:
        """Frame ``i``'s current labels (a read-only view: copy before changing)."""
        over = self.labels_over.get(i)
        out = self.stored_labels(i) if over is None else over
        out.flags.writeable = False
        return out

    def auto_labels(self, i: int) -> np.ndarray:
        """Frame ``i``'s automatic label: the kept one, else the shard's labels when this session
        edited it, else its current labels."""
        if i in self.auto_over:
            return self.labels(i)
        if self.auto_kept[i]:
            return self._cached("auto", i, lambda k: read_auto_labels(self.path, k))
        return self.stored_labels(i)

    # -- changing -----------------------------------------------------------------------------
    def _need_writable(self) -> None:
        if self.read_only:
            raise ReadOnlyError(self.path, f"read-only ({self.read_only_reason}): nothing can be changed")

    def set_labels(self, i: int, labels: np.ndarray, status: int, auto: bool = False) -> None:
        """Frame ``i`` gets ``labels`` and ``status``, durably (journal) before this returns."""
        self._need_writable()
        labels = np.ascontiguousarray(labels, np.uint8)
        self.journal.append([labels_record(i, labels, status, auto)])
        self.labels_over[i] = labels.copy()
        (self.auto_over.add if auto else self.auto_over.discard)(i)
        self.status_over[i] = self.status[i] = int(status)

    def apply(self, i: int, labels: np.ndarray | None, status: int, reason: int, auto: bool = False) -> None:
        """Frame ``i``'s new state (``labels`` None: unchanged) in one durable journal write."""
        self._need_writable()
        recs = []
        if labels is not None:
            labels = np.ascontiguousarray(labels, np.uint8)
            recs.append(labels_record(i, labels, status, auto))
        recs.append(status_record(i, status, reason))
        self.journal.append(recs)
        if labels is not None:
            self.labels_over[i] = labels.copy()
            (self.auto_over.add if auto else self.auto_over.discard)(i)
        self.status_over[i] = self.status[i] = int(status)
        self.reason_over[i] = self.reason[i] = int(reason)

    def set_status(self, i: int, status: int, reason: int = 0) -> None:
        """Frame ``i``'s verdict (and rejection reason digit), durably before this returns."""
        self._need_writable()
        self.journal.append([status_record(i, status, reason)])
        self.status_over[i] = self.status[i] = int(status)
        self.reason_over[i] = self.reason[i] = int(reason)

    def note_cursor(self, i: int) -> None:
        """Remember that the reviewer is on frame ``i`` (not fsync'd: only a convenience)."""
        if not self.read_only:
            rec = cursor_record(i)
            rec["t"] = time.time()
            self.journal.append([rec], durable=False)
            self.cursor, self.cursor_time = i, rec["t"]

    def set_colour_model(self, model: dict) -> None:
        """The shard's colour model becomes ``model`` (on merge), durably."""
        self._need_writable()
        self.journal.append([colour_model_record(model)])
        self.colour_model = dict(model)

    def changes(self) -> ReviewChanges:
        return ReviewChanges(labels=dict(self.labels_over), status=dict(self.status_over),
                             reason=dict(self.reason_over), auto=set(self.auto_over),
                             reasons_text=self.reasons, colour_model=self.colour_model)

    def merge(self, progress: Callable[[int, int], None] | None = None) -> bool:
        """Write the journal's changes into the shard (a new file renamed over the old one), then
        empty the journal (keeping the cursor). False when there was nothing to merge."""
        if self.read_only or not (self.pending or self.colour_model):
            return False
        with self._io_lock:
            rewrite_shard(self.path, self.changes(), progress)
            self.shard.close()
            self.shard = Shard(self.path, "r")
        cursor = self.cursor
        self.journal.remove()
        self._load()
        if cursor is not None:
            self.note_cursor(cursor)
        return True

    def close(self, merge: bool = True, progress=None) -> None:
        """Merge (unless ``merge`` is False: the journal then keeps the changes for the next
        open), close the files and release the lock."""
        try:
            if merge and not self.read_only and hasattr(self, "labels_over"):
                self.merge(progress)
        finally:
            self.journal.close()
            self.shard.close()
            if self.lock is not None:
                self.lock.release()
                self.lock = None


def status_name(code: int) -> str:
    return Status(int(code)).label
