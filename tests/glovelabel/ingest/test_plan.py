"""The pieces of ingest that need no recording: segments, the resume plan, the source hash,
the read options ingest chooses."""

import json
import threading
from concurrent.futures import CancelledError

import pytest

from glovelabel.ingest import IngestOptions, read_options, source_sha256
from glovelabel.ingest.plan import Segments, plan_resume, run_record_path
from glovelabel.ingest.source import SourceHash


def test_segments_cut_source_indices_independently_of_decoding():
    segs = Segments.of(IngestOptions(start=3, end=20, every=2, shard_frames=4), n_frames=None)
    assert segs.source_frames == 8
    assert [segs.index_of(i) for i in (3, 10, 11, 19)] == [0, 0, 1, 2]
    assert segs.source_range(1) == (11, 19) and segs.source_range(2) == (19, 20)
    assert segs.n_selected_from(0) == 9 and segs.n_selected_from(1) == 5 and segs.n_selected_from(5) == 0
    clipped = Segments.of(IngestOptions(end=100), n_frames=24)
    assert clipped.end == 24 and Segments.of(IngestOptions(), n_frames=24).end == 24
    unknown = Segments.of(IngestOptions(shard_frames=10), n_frames=None)
    assert unknown.end is None and unknown.n_selected_from(0) is None and unknown.source_range(0) == (0, 10)


def test_plan_of_an_empty_folder_does_not_ask_for_the_hash(tmp_path):
    def no_hash():
        raise AssertionError("a fresh run must not wait for the hash")

    plan = plan_resume(tmp_path / "missing", "rec", {"p": 1}, no_hash, force=False)
    assert plan.first_segment == 0 and not plan.keep and not plan.already_complete and plan.kept_shards == ()


def test_plan_reads_the_run_record_and_refuses_other_sources(tmp_path):
    rp = run_record_path(tmp_path, "rec")
    rp.write_text(json.dumps({"complete": True, "source_sha256": "abc", "params": {"p": 1}, "n_shards": 0,
                              "n_frames": 7}))
    assert plan_resume(tmp_path, "rec", {"p": 1}, lambda: "abc", force=False).complete_frames == 7
    assert not plan_resume(tmp_path, "rec", {"p": 2}, lambda: "abc", force=False).already_complete
    assert not plan_resume(tmp_path, "rec", {"p": 1}, lambda: "abc", force=True).already_complete
    rp.write_text("{not json")
    assert not plan_resume(tmp_path, "rec", {"p": 1}, lambda: "abc", force=False).already_complete
    (tmp_path / "rec-00000.h5").write_bytes(b"not a shard")  # unreadable: redone, not refused
    plan = plan_resume(tmp_path, "rec", {"p": 1}, lambda: "abc", force=False)
    assert plan.first_segment == 0 and list(plan.existing) == [0]
    assert list(tmp_path.iterdir())  # planning wrote and deleted nothing


def test_source_hash_runs_beside_and_stops_when_left(tmp_path):
    f = tmp_path / "big.bin"
    f.write_bytes(b"x" * (3 << 20))
    with SourceHash(f) as sha:
        assert sha.known is None
        assert sha.result() == source_sha256(f) == sha.known
    stop = threading.Event()
    stop.set()
    with pytest.raises(CancelledError):
        source_sha256(f, stop)


def test_read_options_are_chosen_from_the_ingest_options():
    o = read_options(IngestOptions())
    assert (o.prefetch, o.defer_convert, o.rgb, o.depth_metres, o.busy_consumer) == (0, True, False, False, True)
    assert read_options(IngestOptions(threads=False)).prefetch is None  # the reader's own read-ahead
    assert not read_options(IngestOptions(threads=False)).busy_consumer
    assert not read_options(IngestOptions(compression="lzf")).busy_consumer
    assert read_options(IngestOptions(color_format="raw")).rgb
