import json

import numpy as np
import pytest

from glovelabel.review.journal import (
    Journal,
    JournalError,
    cursor_record,
    decode_labels,
    encode_labels,
    labels_record,
    status_record,
)

ID = {"shard": "a.h5", "n_frames": 4, "height": 6, "width": 5}


def _journal(tmp_path, ident=ID):
    return Journal(tmp_path / "a.h5.review.jsonl", ident, (6, 5))


def test_labels_codec_round_trip_and_size_check():
    lab = np.random.default_rng(0).integers(0, 3, (6, 5), dtype=np.uint8)
    assert np.array_equal(decode_labels(encode_labels(lab), (6, 5)), lab)
    with pytest.raises(ValueError):
        decode_labels(encode_labels(lab), (5, 5))


def test_records_replay_to_the_last_state(tmp_path):
    j = _journal(tmp_path)
    a, b = np.zeros((6, 5), np.uint8), np.ones((6, 5), np.uint8)
    j.append([labels_record(1, a, 3)])
    j.append([labels_record(1, b, 3), status_record(2, 2, 4)])
    j.append([cursor_record(2)], durable=False)
    j.close()
    rep = _journal(tmp_path).replay()
    assert rep.n_records == 4 and not rep.dropped_tail
    assert np.array_equal(rep.labels[1], b) and rep.status == {1: 3, 2: 2} and rep.reason == {2: 4}
    assert rep.cursor == 2
    first = json.loads(j.path.read_text().splitlines()[0])
    assert first["op"] == "journal" and first["shard"] == "a.h5"


def test_a_torn_last_line_is_dropped_and_cut_off(tmp_path):
    j = _journal(tmp_path)
    j.append([status_record(0, 1)])
    j.close()
    whole = j.path.stat().st_size
    with open(j.path, "ab") as f:
        f.write(b'{"op":"status","i":1,"sta')  # a kill in the middle of a write
    rep = _journal(tmp_path).replay()
    assert rep.dropped_tail and rep.status == {0: 1}
    assert j.path.stat().st_size == whole
    j2 = _journal(tmp_path)
    j2.append([status_record(1, 2)])  # appending resumes on a clean line
    j2.close()
    assert _journal(tmp_path).replay().status == {0: 1, 1: 2}


def test_corruption_before_the_end_and_another_shards_journal_are_refused(tmp_path):
    j = _journal(tmp_path)
    j.append([status_record(0, 1), status_record(1, 1)])
    j.close()
    lines = j.path.read_bytes().split(b"\n")
    lines[1] = b"garbage"
    j.path.write_bytes(b"\n".join(lines))
    with pytest.raises(JournalError, match="line 2 is corrupt"):
        _journal(tmp_path).replay()
    j.path.unlink()
    j = _journal(tmp_path)
    j.append([status_record(0, 1)])
    j.close()
    with pytest.raises(JournalError, match="another shard"):
        _journal(tmp_path, {**ID, "n_frames": 5}).replay()
