"""Issue 18: nothing unfinished or corrupt passes as good, no bad input ends in a traceback.

One test (or a few) per class of failure the issue lists; the fault-injection run (kills at many
points of an ingest) is in test_ingest_faults.py, the hpe-train side in
tests/hpe_train/test_integrity.py.
"""

from __future__ import annotations

import errno
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from glovelabel.cliutil import run_app
from glovelabel.errors import ConfigError, ShardError
from glovelabel.ingest import IngestOptions, ingest
from glovelabel.lockfile import OutputLock
from glovelabel.shards import find_shards, open_shard, validate_shard
from glovelabel.shards.complete import IncompleteSetError, set_problems
from glovelabel.shards.integrity import meta_digest

_spec = importlib.util.spec_from_file_location("i18_blobs", Path(__file__).parent / "ingest" / "blobs.py")
blobs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blobs)

N = 20
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    """A 20-frame .mkv (Matroska: a cut copy still opens) with its own intrinsics and depth unit."""
    path = tmp_path_factory.mktemp("rec") / "gloves.mkv"
    blobs.write_recording(path, N, h=120, w=160)
    return path


@pytest.fixture(scope="module")
def done(rec, tmp_path_factory):
    """A finished ingest of ``rec`` in 3 shards (7 + 7 + 6 frames)."""
    out = tmp_path_factory.mktemp("done") / "out"
    ingest(rec, IngestOptions(out_dir=str(out), shard_frames=7), progress=False)
    return out


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _cli(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "glovelabel.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env)


def _one_line(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _one_error_line(err: str) -> str:
    """The one ``error:`` line of a failed command's stderr (ingest logs its colour model there
    before it)."""
    assert "Traceback" not in err
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and err.strip().splitlines()[-1] == errors[0], err
    return errors[0]


def _app_run(argv, capsys):
    from glovelabel.cli import app

    code = run_app(app, [str(a) for a in argv])
    return code, capsys.readouterr()


class _Kill(Exception):
    pass


def _killed_at(rec, out, k, shard_frames=7):
    def cb(n, _idx):
        if n == k:
            raise _Kill

    with pytest.raises(_Kill):
        ingest(rec, IngestOptions(out_dir=str(out), shard_frames=shard_frames), progress=False, on_frame=cb)


# -- an unfinished dataset is never passed off as complete ---------------------------------------
def test_an_interrupted_ingest_is_an_incomplete_set_for_every_reader(rec, tmp_path, capsys):
    out = tmp_path / "out"
    _killed_at(rec, out, 17)  # shards 0 and 1 are finished, shard 2 was being written
    assert sorted(p.name for p in out.glob("*.h5")) == ["gloves-00000.h5", "gloves-00001.h5"]
    assert all(validate_shard(p) == [] for p in out.glob("*.h5"))  # each finished shard is whole ...
    with pytest.raises(IncompleteSetError, match="gloves.ingest.json: the ingest of 'gloves' has not finished"):
        find_shards([out])  # ... but the set is not: every reader of shards goes through here
    assert len(find_shards([out], allow_incomplete=True)) == 2
    code, io = _app_run(["validate", out], capsys)
    assert code == 2 and "has not finished" in io.out and ": OK" not in io.out
    assert io.err.strip() == "error: the set is incomplete (1 problem(s))"
    code, io = _app_run(["info", out, "--json"], capsys)
    doc = json.loads(io.out)
    assert code == 0 and doc["complete"] is False and "has not finished" in doc["incomplete"][0]
    assert "warning: incomplete shard set" in io.err
    code, io = _app_run(["manifest", out], capsys)
    assert code == 2 and "incomplete shard set" in io.err and "--allow-incomplete" in io.err
    code, io = _app_run(["export", out, "--to", tmp_path / "x", "--status", "unreviewed"], capsys)
    assert code == 2 and "incomplete shard set" in io.err and not (tmp_path / "x").exists()
    code, io = _app_run(["export", out, "--to", tmp_path / "x", "--status", "unreviewed", "--allow-incomplete"],
                        capsys)
    assert code == 0 and len(list((tmp_path / "x" / "depth").iterdir())) == 14
    # the rerun finishes the run, and the set is complete
    ingest(rec, IngestOptions(out_dir=str(out), shard_frames=7), progress=False)
    assert len(find_shards([out])) == 3
    code, io = _app_run(["validate", out], capsys)
    assert code == 0 and io.out.count(": OK") == 3


def test_ingest_shards_without_their_run_record_or_beside_a_partial_are_incomplete(done, tmp_path):
    out = _copy(done, tmp_path / "out")
    assert set_problems([out], find_shards([out])) == []
    (out / "gloves.ingest.json").unlink()
    with pytest.raises(IncompleteSetError, match="gloves.ingest.json: missing: the ingest of 'gloves' did not "):
        find_shards([out])
    out2 = _copy(done, tmp_path / "out2")
    (out2 / "gloves-00003.h5.partial").write_bytes(b"a killed writer's")
    with pytest.raises(IncompleteSetError, match="gloves-00003.h5.partial: a shard still being written"):
        find_shards([out2 / "manifest.json"])
    out3 = _copy(done, tmp_path / "out3")
    (out3 / "gloves-00001.h5").unlink()
    with pytest.raises(ShardError, match="gloves-00001.h5: listed in .*manifest.json but missing"):
        find_shards([out3 / "manifest.json"])
    with pytest.raises(IncompleteSetError, match="gloves-00001.h5: listed in gloves.ingest.json but missing"):
        find_shards([out3])


def test_a_truncated_container_is_refused_unless_accepted(rec, tmp_path, capsys):
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(rec.read_bytes()[: rec.stat().st_size // 2])
    out = tmp_path / "out"
    code, io = _app_run(["ingest", cut, "-o", out, "--no-progress"], capsys)
    assert code == 2 and "truncated recording (frames end at" in io.err and "--allow-truncated" in io.err
    _one_error_line(io.err)
    with pytest.raises(IncompleteSetError, match="has not finished"):
        find_shards([out])
    code, io = _app_run(["ingest", cut, "-o", out, "--no-progress", "--allow-truncated"], capsys)
    assert code == 0 and "recording truncated (accepted with --allow-truncated): frames end at" in io.out
    record = json.loads((out / "cut.ingest.json").read_text())
    assert record["complete"] is True and record["source_truncated"].startswith("frames end at")
    assert 0 < record["n_frames"] < N
    assert len(find_shards([out])) >= 1


# -- one writer per output ---------------------------------------------------------------------
def test_a_second_ingest_into_a_folder_being_written_is_refused_by_name(rec, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with OutputLock(out / ".glovelabel.lock", "ingest other.mkv"):
        r = _cli("ingest", rec, "-o", out, "--no-progress")
        line = _one_line(r, str(out), "in use by ingest other.mkv (pid", "wait for it to finish")
        assert f"pid {os.getpid()} " in line
        assert not list(out.glob("*.h5")) and not (out / "gloves.ingest.json").exists()
        from glovelabel.shards.complete import lock_holder

        # what a reader in another process sees while a writer holds the folder
        probe = ("import sys; from pathlib import Path; from glovelabel.shards.complete import lock_holder; "
                 f"print(lock_holder(Path({str(out)!r})))")
        seen = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                              env={**os.environ, "PYTHONPATH": str(REPO)}).stdout
        assert "ingest other.mkv (pid" in seen
        assert lock_holder(out) is None  # this process is the writer itself
    assert not (out / ".glovelabel.lock").exists()


# -- a truncated shard is not "locked" ---------------------------------------------------------
def test_a_truncated_shard_says_truncated_not_locked(done, tmp_path):
    p = tmp_path / "cut.h5"
    data = (done / "gloves-00000.h5").read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ShardError) as e:
        open_shard(p)
    assert "truncated" in str(e.value) and "locked" not in str(e.value)
    assert "truncated" in validate_shard(p)[0] and "locked" not in validate_shard(p)[0]


# -- no tracebacks: OS errors, full disks ------------------------------------------------------
def test_outputs_through_a_file_are_one_line(rec, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    _one_line(_cli("ingest", rec, "-o", blocker / "out", "--no-progress"), str(blocker / "out"),
              "cannot create the output folder (a path component is not a directory)")
    _one_line(_cli("seed", rec, "-o", blocker / "m.json"), "m.json", "not a directory")


def test_an_os_error_no_writer_handled_is_still_one_line(capsys):
    import typer

    app = typer.Typer()

    @app.command()
    def boom() -> None:
        raise PermissionError(errno.EACCES, "Permission denied", "/srv/data/x.h5")

    assert run_app(app, []) == 2
    assert capsys.readouterr().err.strip() == "error: /srv/data/x.h5: permission denied"


def test_disk_full_during_ingest_is_one_line_and_leaves_no_half_shard(rec, tmp_path, monkeypatch, capsys):
    from glovelabel.shards import writer as shard_writer

    real = shard_writer.ShardWriter._write_frame
    calls = {"n": 0}

    def full(self, i, frame):
        calls["n"] += 1
        if calls["n"] == 10:  # the third frame of the second shard
            raise OSError(None, "Can't write data (file write failed: errno = 28, error message = 'No space "
                                "left on device')")
        return real(self, i, frame)

    monkeypatch.setattr(shard_writer.ShardWriter, "_write_frame", full)
    out = tmp_path / "out"
    code, io = _app_run(["ingest", rec, "-o", out, "--shard-frames", "7", "--no-progress"], capsys)
    assert code == 2
    assert "gloves-00001.h5: cannot write the shard (no space left on the device)" in _one_error_line(io.err)
    assert sorted(p.name for p in out.iterdir()) == ["gloves-00000.h5", "gloves.ingest.json"]  # no partial
    with pytest.raises(IncompleteSetError):
        find_shards([out])


def test_disk_full_during_export_leaves_the_output_as_it_was(done, tmp_path, monkeypatch, capsys):
    from glovelabel import export as export_mod

    real = export_mod._png
    calls = {"n": 0}

    def full(img):
        calls["n"] += 1
        if calls["n"] == 12:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(img)

    monkeypatch.setattr(export_mod, "_png", full)
    new, filled = tmp_path / "new", tmp_path / "filled"
    filled.mkdir()
    (filled / "keep.txt").write_text("earlier export")
    for to, extra in ((new, []), (filled, ["--force"])):
        code, io = _app_run(["export", done, "--to", to, "--status", "unreviewed", *extra], capsys)
        assert code == 2 and "Traceback" not in io.err
        assert f"{to}: export failed (no space left on the device); nothing was written to it" in io.err
        calls["n"] = 0
    assert not new.exists() and [p.name for p in filled.iterdir()] == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["filled"]  # no staging folder, no lock file left


# -- options validated before work; an option that cannot apply is an error --------------------
@pytest.mark.parametrize("kw, message", [
    ({"intrinsics": "nan,100,80,60"}, "--intrinsics needs finite values"),
    ({"intrinsics": "a,b"}, "--intrinsics must be fx,fy,cx,cy"),
    ({"intrinsics": "100,100,80"}, "--intrinsics must be fx,fy,cx,cy"),
    ({"intrinsics": "0,100,80,60"}, "fx and fy positive"),
    ({"depth_scale": 0.0}, "--depth-scale must be a positive number"),
    ({"depth_scale": float("inf")}, "--depth-scale must be a positive number"),
])
def test_bad_override_values_are_refused_up_front(kw, message):
    with pytest.raises(ConfigError, match=message):
        IngestOptions(**kw)


def test_overrides_the_recording_overrules_are_errors(rec, tmp_path, capsys):
    out = tmp_path / "out"
    for opt, val, what in (("--intrinsics", "100,100,80,60", "intrinsics come"),
                           ("--depth-scale", "1000", "depth unit comes")):
        code, io = _app_run(["ingest", rec, "-o", out, opt, val, "--no-progress"], capsys)
        assert code == 2 and f"{opt} cannot apply to {rec}: its {what} from" in _one_error_line(io.err)
    model = tmp_path / "m.json"
    code, io = _app_run(["seed", rec, "-o", model, "--intrinsics", "nan,1,2,3"], capsys)
    assert code == 2 and "--intrinsics needs finite values" in io.err and not model.exists()
    assert not out.exists()


# -- corruption that validate must catch ------------------------------------------------------
def _rewrite_meta(f: h5py.File, **attrs) -> None:
    for k, v in attrs.items():
        f.attrs[k] = v
    f.attrs["meta_sha256"] = meta_digest(f.attrs)  # a consistent forgery: only the pins can tell


def test_validate_catches_flipped_bytes_altered_attributes_and_bad_indices(done, tmp_path):
    out = _copy(done, tmp_path / "out")
    p = out / "gloves-00001.h5"
    with h5py.File(p, "r+") as f:
        jpg = f["color"][3].copy()
        jpg[len(jpg) // 2] ^= 0x10  # one bit deep inside the entropy-coded data: still "a JPEG"
        f["color"][3] = jpg
    assert validate_shard(p) == ["1 colour JPEG(s) do not match their checksum (first: frame 3): the bytes "
                                 "changed after writing"]
    q = out / "gloves-00000.h5"
    with h5py.File(q, "r+") as f:
        _, chunk = f["depth"].id.read_direct_chunk((2, 0, 0))
        b = bytearray(chunk)
        b[len(b) // 2] ^= 0x01
        f["depth"].id.write_direct_chunk((2, 0, 0), bytes(b))
    assert any("depth chunk(s) do not match their checksum (first: frame 2)" in x for x in validate_shard(q))
    r = out / "gloves-00002.h5"
    with h5py.File(r, "r+") as f:
        intr = json.loads(f.attrs["intrinsics"])
        f.attrs["intrinsics"] = json.dumps({**intr, "fx": intr["fx"] * 1.01})
    assert validate_shard(r)[0].startswith("metadata was altered after writing")


def test_duplicated_and_decreasing_source_indices_are_caught(done, tmp_path):
    p = _copy(done, tmp_path / "out") / "gloves-00000.h5"
    with h5py.File(p, "r+") as f:
        si = f["source_index"][:]
        si[3] = si[2]
        f["source_index"][:] = si
    assert "source_index is not strictly increasing: frame 3 duplicated (2 then 2)" in validate_shard(p)
    with h5py.File(p, "r+") as f:
        si[3], si[4] = 5, 4
        f["source_index"][:] = si
    assert "source_index is not strictly increasing: frame 4 decreases (5 then 4)" in validate_shard(p)


def test_attributes_disagreeing_with_the_run_record_or_manifest_are_caught(done, tmp_path, capsys):
    out = _copy(done, tmp_path / "out")
    p = out / "gloves-00001.h5"
    with h5py.File(p, "r+") as f:
        _rewrite_meta(f, depth_unit_m=0.002)
    assert validate_shard(p) == []  # self-consistent ...
    problems = set_problems([out], find_shards([out], allow_incomplete=True))
    assert f"{p}: metadata (intrinsics, depth unit, source, parameters) differs from the manifest manifest.json" \
        in problems
    assert f"{p}: metadata (intrinsics, depth unit, source, parameters) differs from the run record " \
           "gloves.ingest.json" in problems
    code, io = _app_run(["validate", out], capsys)
    assert code == 2 and "differs from the run record" in io.out


def test_review_edits_keep_a_set_complete_and_its_shards_valid(done, tmp_path):
    out = _copy(done, tmp_path / "out")
    p = out / "gloves-00001.h5"
    with open_shard(p, "r+") as sh:
        lab = sh.labels(2)
        lab[:10] = 2
        sh.set_labels(2, lab)  # the labels' CRC is refreshed with them
        sh.set_status(4, "accepted")
    assert validate_shard(p) == []
    assert set_problems([out], find_shards([out])) == []


# -- hints that point somewhere --------------------------------------------------------------
def test_the_registration_hint_names_no_cli_option_that_does_not_exist():
    text = (REPO / "glovelabel" / "readers" / "container.py").read_text()
    assert "pass registration" not in text and "the CLI has no option for this" in text


def test_the_reviewers_rewrite_keeps_a_set_complete_and_its_shards_valid(done, tmp_path):
    from glovelabel.shards import ReviewChanges, Status, rewrite_shard

    out = _copy(done, tmp_path / "out")
    p = out / "gloves-00001.h5"
    with open_shard(p) as sh:
        lab = sh.labels(2)
    lab[:10] = 2
    rewrite_shard(p, ReviewChanges(labels={2: lab}, status={2: int(Status.EDITED), 4: int(Status.ACCEPTED)}))
    with open_shard(p) as sh:
        assert (sh.labels(2)[:10] == 2).all() and int(sh.status[4]) == int(Status.ACCEPTED)
    assert validate_shard(p) == []
    assert set_problems([out], find_shards([out])) == []


def test_a_reseeded_colour_model_keeps_the_set_complete(done, tmp_path):
    from glovelabel.shards import ReviewChanges, rewrite_shard

    out = _copy(done, tmp_path / "out")
    p = out / "gloves-00000.h5"
    with open_shard(p) as sh:
        model = dict(sh.meta.colour_model or {})
    rewrite_shard(p, ReviewChanges(colour_model={**model, "reseeded": True}))
    assert validate_shard(p) == []
    assert set_problems([out], find_shards([out])) == []
    # a pin that did not match before the rewrite is not carried over: earlier damage still shows
    rec_p = out / "gloves.ingest.json"
    doc = json.loads(rec_p.read_text())
    doc["shards"][1]["meta_sha256"] = "0" * 64
    rec_p.write_text(json.dumps(doc))
    q = out / "gloves-00001.h5"
    rewrite_shard(q, ReviewChanges(colour_model={**model, "reseeded": 2}))
    assert any("gloves-00001.h5" in s and "metadata" in s for s in set_problems([out], list(out.glob("*.h5"))))
