"""One writer per output: the lock refuses a live holder (naming it) and takes over a dead one's."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from glovelabel.errors import InputError
from glovelabel.lockfile import LockedError, OutputLock, read_holder

HOLD = textwrap.dedent("""
    import sys, time
    from glovelabel.lockfile import OutputLock
    lock = OutputLock(sys.argv[1], "ingest take1.mov").acquire()
    print("held", flush=True)
    time.sleep(60)
""")


def _holder(path):
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_acquire_release_and_reacquire(tmp_path):
    path = tmp_path / ".lock"
    with OutputLock(path, "export") as lock:
        assert lock.held and path.is_file()
        h = read_holder(path)
        assert h.pid == os.getpid() and h.purpose == "export"
    assert not path.exists() and not lock.held
    with OutputLock(path, "export again") as again:
        assert again.took_over is None


def test_a_live_holder_is_named_in_the_refusal(tmp_path):
    path = tmp_path / ".lock"
    p = _holder(path)
    try:
        with pytest.raises(LockedError) as e:
            OutputLock(path, "second ingest").acquire()
        msg = str(e.value)
        assert msg.startswith(f"{tmp_path}: in use by ingest take1.mov (pid {p.pid} on ")
        assert "\n" not in msg
    finally:
        p.kill()
        p.wait()


def test_the_lock_of_a_killed_holder_is_taken_over(tmp_path):
    path = tmp_path / ".lock"
    p = _holder(path)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert path.exists()  # left behind by the dead writer
    with OutputLock(path, "rerun") as lock:
        assert lock.took_over is not None and lock.took_over.pid == p.pid
        assert read_holder(path).pid == os.getpid()


def test_two_locks_in_one_process_exclude_each_other(tmp_path):
    path = tmp_path / ".lock"
    with OutputLock(path, "first"):
        with pytest.raises(LockedError, match="in use by first"):
            OutputLock(path, "second").acquire()


def test_a_folder_that_cannot_hold_the_lock_is_one_clear_error(tmp_path):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    with pytest.raises(InputError, match="file: cannot create a lock file here \\(Not a directory\\)"):
        OutputLock(not_a_dir / ".lock", "x").acquire()
