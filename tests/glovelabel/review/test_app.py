"""The Textual app driven headlessly (App.run_test / Pilot): mouse strokes, undo/redo, fill,
verdicts, navigation, carrying an edit, then the shard checked with h5py; reopening resumes."""

import asyncio

import h5py
import numpy as np

from glovelabel.review.app import make_app
from glovelabel.review.screens.dialogs import ConfirmScreen, HelpScreen
from glovelabel.review.session import ReviewSession
from glovelabel.review.widgets.frame_view import FrameView
from glovelabel.review.widgets.status_bar import status_text
from glovelabel.shards import Status

SIZE = (120, 40)


def _cell(fv: FrameView, x: int, y: int) -> tuple[int, int]:
    """The cell (column, row inside the view) showing image pixel (x, y)."""
    cx, cy = fv._vp.to_canvas(x + 0.5, y + 0.5)
    return int(cx), int(cy // 2)


async def _drag(pilot, fv, points):
    await pilot.mouse_down(fv, offset=_cell(fv, *points[0]))
    for p in points[1:-1]:
        await pilot.hover(fv, offset=_cell(fv, *p))
    await pilot.mouse_up(fv, offset=_cell(fv, *points[-1]))


async def _script(session: ReviewSession) -> dict:
    seen = {}
    app = make_app(session)
    async with app.run_test(size=SIZE) as pilot:
        fv = app.main.query_one(FrameView)
        await pilot.press("l")
        await _drag(pilot, fv, [(30, 48), (45, 48), (55, 48), (62, 48)])  # fast drag: points far apart
        seen["stroke"] = int(session.labels()[48, 50])
        await pilot.press("z")
        seen["undone"] = int(session.labels()[48, 50])
        await pilot.press("y")
        seen["redone"] = int(session.labels()[48, 50])
        await pilot.press("F", "r")  # fill the left hand (and the stroke joined to it) with right
        await pilot.click(fv, offset=_cell(fv, 30, 48))
        await pilot.press("a")  # frame 0 edited + accepted -> frame 1
        await pilot.press("x", "2")  # reject frame 1, reason 2 -> frame 2
        await pilot.press("n", "n", "p")  # 3, 4, back to 3
        seen["nav"] = session.current.index
        await pilot.press("b", "l")
        await _drag(pilot, fv, [(60, 20), (70, 20)])  # frame 3: a left stroke on the table
        await pilot.press("c")  # carry to the next 5 frames: preview
        seen["preview"] = isinstance(app.screen, ConfirmScreen)
        await pilot.press("enter")
        await pilot.press("question_mark")
        seen["help"] = isinstance(app.screen, HelpScreen)
        await pilot.press("escape")
        seen["status"] = status_text(session, app.main.options).plain
        await pilot.press("q")
    return seen


def test_pilot_review_lands_in_the_shard_and_reopens(shard):
    s = ReviewSession([shard])
    seen = asyncio.run(_script(s))
    assert (seen["stroke"], seen["undone"], seen["redone"]) == (1, 0, 1)
    assert seen["nav"] == 3 and seen["preview"] and seen["help"]
    assert "frame 4/8" in seen["status"] and "edited" in seen["status"]
    s.close()
    with h5py.File(shard) as f:
        st, lab, reason = f["status"][:], f["labels"][:], f["review_reason"][:]
    E, R = int(Status.EDITED), int(Status.REJECTED)
    assert st.tolist() == [E, R, 0, E, E, E, E, E]
    assert reason[1] == 2
    assert lab[0][48, 30] == 2 and lab[0][48, 50] == 2 and lab[0][48, 90] == 2  # filled with right
    for k in range(3, 8):
        assert lab[k][20, 65] == 1, k  # the stroke on frame 3, carried to 4..7 (same depth: table)
    assert lab[2][20, 65] == 0
    s2 = ReviewSession([shard])  # reopening: the cursor where the reviewer was
    assert s2.current.index == 3 and s2.status(s2.frames[1]) == Status.REJECTED
    assert np.array_equal(s2.labels(s2.frames[4]), lab[4])
    s2.close()


def test_read_only_banner(shard):
    s = ReviewSession([shard], read_only=True)

    async def run():
        app = make_app(s)
        async with app.run_test(size=SIZE) as pilot:
            banner = app.main.query_one("#banner")
            await pilot.press("a")
            return banner.has_class("shown"), str(banner.render()), status_text(s, app.main.options).plain

    shown, text, status = asyncio.run(run())
    assert shown and "READ-ONLY" in text and "read-only" in status
    assert s.counts()["unreviewed"] == 8
    s.close()


def test_rebinding_from_the_keymap(shard):
    s = ReviewSession([shard])

    async def run():
        app = make_app(s, {"accept": "enter"})
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("a")  # no longer bound
            await pilot.press("enter")
            return s.counts()["accepted"], s.current.index

    assert asyncio.run(run()) == (1, 1)
    s.close(merge=False)



def _shown(fv: FrameView) -> list[str]:
    """The frame view's cells as text + styles (what the terminal is sent for each row)."""
    return [repr(strip._segments) for strip in fv._strips]


def test_next_frame_drawn_ahead_and_never_stale(shard):
    from glovelabel.review.widgets.cells import canvas_strips

    s = ReviewSession([shard])

    async def run():
        app = make_app(s)
        async with app.run_test(size=SIZE) as pilot:
            fv = app.main.query_one(FrameView)
            await pilot.pause(0.2)  # the reviewer looks at frame 0: frame 1 is drawn ahead
            await app.workers.wait_for_complete()
            ahead = fv._drawn.get(s.neighbour(s.current, 1))  # drawn while frame 0 is shown
            await pilot.press("n")
            used_ahead = ahead is not None and all(a is b for a, b in zip(fv._strips, ahead.strips, strict=True))
            before = _shown(fv)
            await pilot.press("s")  # swap hands: new labels, so the drawing must be made again
            now = [repr(x._segments) for x in canvas_strips(fv._draw(s.current).canvas)]
            await pilot.press("q")
        return used_ahead, before, _shown(fv), now

    used_ahead, before, after, now = asyncio.run(run())
    assert used_ahead  # the key showed the drawing made ahead, not a new one
    assert after == now and after != before  # after the edit: the new labels, not the old drawing
    s.close(merge=False)
