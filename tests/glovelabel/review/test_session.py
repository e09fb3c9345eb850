"""The session model on its own (no Textual): verdicts, edits, undo across frames, carry,
stable runs, the suspicion queue, persistence, locking, read-only, re-seeding."""

import os

import h5py
import numpy as np
import pytest
from review_helpers import frame, write_review_shard

from glovelabel.errors import ShardError
from glovelabel.lockfile import LockedError
from glovelabel.review.session import ReviewSession
from glovelabel.review.store import ReadOnlyError
from glovelabel.shards import Status, read_auto_labels, validate_shard

U, A, R, E = (int(s) for s in (Status.UNREVIEWED, Status.ACCEPTED, Status.REJECTED, Status.EDITED))


def _h5(path):
    with h5py.File(path) as f:
        return f["status"][:], f["labels"][:], f["review_reason"][:] if "review_reason" in f else None


def test_verdicts_move_on_and_are_merged_into_the_shard(shard):
    s = ReviewSession([shard])
    assert s.current.index == 0
    s.accept()
    s.reject()
    assert s.set_reason(4).index == 1  # the digit after x names the frame just rejected
    assert s.current.index == 2
    s.close()
    st, _, reason = _h5(shard)
    assert st.tolist() == [A, R, U, U, U, U, U, U] and reason.tolist()[:2] == [0, 4]
    assert validate_shard(shard) == []
    assert not (shard.parent / (shard.name + ".review.lock")).exists()


def test_brush_keeps_the_other_hand_and_undo_redo_work_across_frames(shard):
    s = ReviewSession([shard])
    before = np.array(s.labels())
    s.tool.cls, s.tool.radius = 1, 3
    s.begin_stroke(30, 48)  # inside the left disc, then across to the right disc (x = 90)
    s.extend_stroke(115, 48)
    step = s.end_stroke()
    lab = s.labels()
    assert step.name == "brush" and s.status() == Status.EDITED
    assert lab[48, 60] == 1 and lab[48, 90] == 2  # the gap between the hands is painted; right hand kept
    assert lab[48, 110] == 1  # past the right disc, background is painted again
    s.next()
    s.next()
    assert s.undo().name == "brush" and s.current.index == 0  # undo goes back to the frame
    assert np.array_equal(s.labels(), before) and s.status() == Status.UNREVIEWED
    s.redo()
    assert np.array_equal(s.labels(), lab)
    s.tool.overwrite = True
    s.begin_stroke(80, 48)
    s.extend_stroke(100, 48)
    s.end_stroke()
    assert s.labels()[48, 90] == 1
    s.close()


def test_eraser_fill_blob_grow_swap_copy_reset(shard):
    s = ReviewSession([shard])
    s.tool.cls = 2
    s.tool.tool = "eraser"
    s.begin_stroke(30, 48, erase=True)  # erasing "right" over the left hand does nothing
    assert s.end_stroke() is None
    s.tool.cls = 1
    s.begin_stroke(30, 48, erase=True)
    s.end_stroke()
    assert s.labels()[48, 30] == 0 and s.labels()[48, 90] == 2
    s.fill(5, 5)  # the background around the hands -> left; the erased hole is not joined to it
    assert s.labels()[5, 5] == 1 and s.labels()[48, 90] == 2 and s.labels()[48, 30] == 0
    s.undo()
    s.delete_blob(90, 48)
    assert not (s.labels() == 2).any()
    s.reset_to_auto()
    assert np.array_equal(s.labels(), frame(0)[1]) and s.status() == Status.UNREVIEWED
    s.grow()
    assert (s.labels() == 1).sum() > (frame(0)[1] == 1).sum()
    s.swap_hands()
    assert s.labels()[48, 30] == 2
    s.next()
    s.copy_previous()
    assert s.labels()[48, 30] == 2
    s.close()
    with h5py.File(shard) as f:
        assert f["auto_labels_kept"][:2].tolist() == [1, 1]
    assert np.array_equal(read_auto_labels(shard, 1), frame(1)[1])


def test_carry_an_edit_forward_limited_to_similar_depth(shard):
    s = ReviewSession([shard])
    s.tool.cls, s.tool.radius = 1, 2
    s.begin_stroke(30, 20)  # above the left disc, on the table (0.9 m)
    s.extend_stroke(40, 20)
    s.end_stroke()
    s.tool.cls = 0
    s.begin_stroke(30, 48)  # erase the left disc's centre (0.5 m)
    s.end_stroke()
    preview = s.carry_preview(3)
    assert [r.index for r, _, _ in preview.targets] == [1, 2, 3]
    for _ref, new, px in preview.targets:
        assert px > 0 and new[20, 35] == 1 and new[48, 30] == 0
    s.apply_carry(preview)
    assert [int(s.status(r)) for r, _, _ in preview.targets] == [E, E, E]
    assert s.undo().name == "carry to 3 frames"  # one step
    assert all(s.status(r) == Status.UNREVIEWED for r, _, _ in preview.targets)
    s.close(merge=False)


def test_carry_stops_where_the_depth_differs(shard):
    s = ReviewSession([shard])
    s.tool.cls, s.tool.radius, s.tool.overwrite = 2, 1, True
    for x in (17, 30):  # both on the left hand (0.5 m) in frame 0
        s.begin_stroke(x, 48)
        s.end_stroke()
    (ref, new, _), = s.carry_preview(3).targets[2:]
    assert ref.index == 3
    assert new[48, 30] == 2  # still the hand in frame 3: carried
    assert new[48, 17] == 0  # the hand moved away, that pixel is the table (0.9 m) now: not carried
    s.close(merge=False)


def test_stable_run_and_suspicion_queue(tmp_path):
    path = write_review_shard(tmp_path / "rec01-00000.h5", n=10, swap_at=(6,))
    s = ReviewSession([path])
    run = s.stable_run()
    assert [r.index for r in run] == [0, 1, 2, 3, 4, 5]  # frame 6 (swapped) breaks the smooth run
    s.accept_run(run)
    assert s.current.index == 6 and s.counts()["accepted"] == 6
    s.set_order("suspicion")
    assert s.current.index == 6
    sus = s.suspicion()
    assert sus.score >= 1.5 and "swapped" in sus.explain()
    s.set_filter([Status.ACCEPTED])
    assert s.status() == Status.ACCEPTED
    s.set_filter(None)
    s.close()


def test_journal_replayed_after_a_crash_and_cursor_resumed(shard):
    s = ReviewSession([shard])
    s.accept()
    s.accept()
    s.tool.cls = 2
    s.begin_stroke(60, 10)
    s.end_stroke()
    s.jump(5)
    edited = np.array(s.labels(s.frames[2]))
    # no close(): as if killed; the lock dies with the process, emulated by releasing it
    s.shards[0].lock.release()
    s2 = ReviewSession([shard])
    assert s2.shards[0].replayed >= 3 and s2.current.index == 4
    assert s2.status(s2.frames[0]) == Status.ACCEPTED and s2.status(s2.frames[2]) == Status.EDITED
    assert np.array_equal(s2.labels(s2.frames[2]), edited)
    s2.close()
    st, labels, _ = _h5(shard)
    assert st.tolist()[:3] == [A, A, E] and np.array_equal(labels[2], edited)


def test_second_reviewer_refused_naming_the_holder(shard):
    s = ReviewSession([shard])
    with pytest.raises(LockedError, match=f"glovelabel review {shard.name}.*pid {os.getpid()}"):
        ReviewSession([shard])
    s.close()


def test_read_only_shard_opens_read_only(shard):
    os.chmod(shard, 0o444)
    try:
        s = ReviewSession([shard])
        assert s.read_only and "not writable" in s.state().read_only_reason
        with pytest.raises(ReadOnlyError):
            s.accept()
        s.next()  # looking still works
        s.close()
    finally:
        os.chmod(shard, 0o644)


def test_wrong_schema_and_missing_file(tmp_path, shard):
    with h5py.File(shard, "r+") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(ShardError, match="unsupported schema_version"):
        ReviewSession([shard])
    with pytest.raises(ShardError, match="no such shard"):
        ReviewSession([tmp_path / "nope.h5"])


def test_reseed_relabels_only_unreviewed_frames(shard):
    s = ReviewSession([shard])
    s.accept()  # frame 0 reviewed
    s.tool.cls = 1
    s.begin_stroke(110, 80)  # frame 1 edited: a blob the colour model would not find
    s.end_stroke()
    s.jump(3)
    s.swap_hands()  # frame 2 unreviewed, frame 3 edited (swapped)
    s.jump(3)
    model = s.reseed_model()  # the swapped frame seeds a swapped model
    step = s.relabel_unreviewed(model)
    assert step is not None
    for k in (0, 1, 2):
        ref = s.frames[k]
        assert s.status(ref) != Status.UNREVIEWED or s.labels(ref)[48, 30 + k] == 2  # re-labelled, swapped
    assert s.labels(s.frames[1])[80, 110] == 1  # the edited frame kept its edit
    s.close()
    with h5py.File(shard) as f:
        assert '"review-reseed"' in f.attrs["colour_model"]


def test_grabcut_in_a_rectangle_finds_the_hand(shard):
    s = ReviewSession([shard])
    truth = frame(0)[1] == 1
    s.delete_blob(30, 48)
    assert not (s.labels() == 1).any()
    s.tool.cls = 1
    s.grabcut((10, 28, 40, 40))  # a box around the left disc
    got = s.labels() == 1
    iou = (got & truth).sum() / (got | truth).sum()
    assert iou > 0.8, iou
    assert (s.labels() == 2).sum() == (frame(0)[1] == 2).sum()  # the right hand untouched
    s.close(merge=False)
