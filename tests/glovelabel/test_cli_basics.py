import subprocess
import sys


def _run(*args):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True)


def test_glovelabel_help_and_version():
    r = _run("glovelabel.cli", "--version")
    assert r.returncode == 0 and r.stdout.startswith("glovelabel ")


def test_hpe_train_unknown_model_is_one_line_exit_2():
    r = _run("hpe_train.cli", "profile", "no-such-model")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "unknown model" in r.stderr
