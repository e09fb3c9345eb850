"""The user's path: ingest -> review (scripted through the app) -> export and training with
their defaults, which take the accepted and edited frames only."""

import asyncio
import csv
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from glovelabel.cliutil import run_app
from glovelabel.ingest import IngestOptions, ingest
from glovelabel.review.app import make_app
from glovelabel.review.session import ReviewSession
from glovelabel.review.widgets.frame_view import FrameView
from glovelabel.shards import find_shards, open_shard

REPO = Path(__file__).resolve().parents[3]
_spec = importlib.util.spec_from_file_location("review_blobs", REPO / "tests" / "glovelabel" / "ingest" / "blobs.py")
blobs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(blobs)


async def _review(paths):
    s = ReviewSession(paths)
    app = make_app(s)
    async with app.run_test(size=(120, 40)) as pilot:
        await pilot.press(*"aaaa")  # frames 0-3 accepted
        await pilot.press("x", "1", "x")  # 4, 5 rejected
        fv = app.main.query_one(FrameView)
        cx, cy = fv._vp.to_canvas(20, 20)
        await pilot.mouse_down(fv, offset=(int(cx), int(cy // 2)))
        await pilot.mouse_up(fv, offset=(int(cx) + 3, int(cy // 2)))
        await pilot.press("a")  # 6 edited
        await pilot.press("q")
    s.close()
    return s.counts()


@pytest.mark.slow
def test_ingest_review_export_and_train_with_defaults(tmp_path):
    rec = tmp_path / "gloves.mov"
    blobs.write_recording(rec, 12)
    out = tmp_path / "shards"
    ingest(rec, IngestOptions(out_dir=str(out), subject_id="s1"), progress=False)
    paths = find_shards([out])
    counts = asyncio.run(_review(paths))
    assert (counts["accepted"], counts["edited"], counts["rejected"]) == (4, 1, 2)
    assert sum(open_shard(p).status_counts()["edited"] for p in paths) == 1

    exp = tmp_path / "export"
    r = subprocess.run([sys.executable, "-m", "glovelabel.cli", "export", str(out), "--to", str(exp)],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    with open(exp / "index.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["status"] for r in rows) == ["accepted"] * 4 + ["edited"]

    from hpe_train.cli import app

    run = tmp_path / "run"
    code = run_app(app, ["seg", "train", "--data", str(out), "--out", str(run), "--epochs", "1", "--size", "64x48",
                         "--batch-size", "4", "--workers", "0", "--quiet", "--device", "cpu", "--threads", "1",
                         "--val-fraction", "0"])
    assert code == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["train_data"]["frames"] == 5, cfg["train_data"]
