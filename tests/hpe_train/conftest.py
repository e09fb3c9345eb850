"""Fixtures shared by the hpe_train tests: a launcher of 2-process Gloo runs."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time

import pytest

# Prepended to every rank script: ``poison(loss)`` turns rank 1's NAN_AT-th loss (1-based) into NaN.
NAN_PRELUDE = textwrap.dedent("""
    import os, sys, torch
    torch.set_num_threads(1)
    RANK = int(os.environ["RANK"])
    NAN_AT = int(os.environ.get("NAN_AT", "0"))
    calls = [0]

    def poison(loss):
        calls[0] += 1
        return loss * float("nan") if RANK == 1 and calls[0] == NAN_AT else loss
""")


class TwoRanks:
    """Runs a script as rank 0 and rank 1 of a Gloo group, each a plain child process with
    RANK / WORLD_SIZE / MASTER_* set as torchrun would. No launcher kills the survivors when one
    rank fails, so a rank left waiting in a collective shows up as a timeout, not hidden."""

    timeout_s = 150

    def __init__(self, tmp_path, repo_root):
        self.tmp_path, self.repo_root = tmp_path, repo_root

    def run(self, body: str, args: list[str], nan_at: int = 0) -> list[tuple[int, str]]:
        """[(exit code, stderr)] of each rank; fails the test (after killing both) when a rank is
        still running after ``timeout_s`` seconds."""
        path = self.tmp_path / "rank_script.py"
        path.write_text(NAN_PRELUDE + textwrap.dedent(body))
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        env = {**os.environ, "PYTHONPATH": str(self.repo_root), "OMP_NUM_THREADS": "1", "WORLD_SIZE": "2",
               "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "NAN_AT": str(nan_at)}
        procs = [subprocess.Popen([sys.executable, str(path), *map(str, args)], cwd=self.tmp_path, text=True,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  env={**env, "RANK": str(r), "LOCAL_RANK": str(r)}) for r in (0, 1)]
        deadline = time.monotonic() + self.timeout_s
        results = []
        try:
            for r, p in enumerate(procs):
                try:
                    _, err = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pytest.fail(f"rank {r} still running after {self.timeout_s} s (hangs after the other rank stopped)")
                results.append((p.returncode, err))
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.communicate()
        return results

    @staticmethod
    def assert_nan_stopped(results: list[tuple[int, str]], where: str) -> None:
        """Both ranks exited with code 2 and the one-line NaN error naming ``where``."""
        for rank, (code, err) in enumerate(results):
            assert code == 2, f"rank {rank} exit {code}: {err[-2000:]}"
            lines = [" ".join(ln.split()) for ln in err.splitlines() if ln.startswith("error:")]
            assert len(lines) == 1, err[-2000:]
            assert f"NaN loss at {where} (on 1 of 2 ranks)" in lines[0], lines[0]
            assert "last good checkpoint was kept" in " ".join(err.split()) and "Traceback" not in err


@pytest.fixture
def two_ranks(tmp_path, repo_root) -> TwoRanks:
    return TwoRanks(tmp_path, repo_root)
