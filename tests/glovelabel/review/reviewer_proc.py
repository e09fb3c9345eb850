"""A reviewer process for the SIGKILL test: runs the app headlessly on SHARD, accepts two frames,
paints a stroke, starts a second stroke and never finishes it, printing a line after each step
(the test kills it with SIGKILL after the last line)."""

import asyncio
import sys
import time

from glovelabel.review.app import make_app
from glovelabel.review.session import ReviewSession
from glovelabel.review.widgets.frame_view import FrameView


def cell(fv, x, y):
    cx, cy = fv._vp.to_canvas(x + 0.5, y + 0.5)
    return int(cx), int(cy // 2)


async def main(path):
    s = ReviewSession([path])
    app = make_app(s)
    async with app.run_test(size=(120, 40)) as pilot:
        fv = app.main.query_one(FrameView)
        await pilot.press("a", "a")
        print("accepted 2", flush=True)
        await pilot.mouse_down(fv, offset=cell(fv, 60, 20))
        await pilot.hover(fv, offset=cell(fv, 70, 20))
        await pilot.mouse_up(fv, offset=cell(fv, 75, 20))
        print("stroke done", flush=True)
        await pilot.mouse_down(fv, offset=cell(fv, 60, 80))
        await pilot.hover(fv, offset=cell(fv, 70, 80))
        print("mid-stroke", flush=True)
        time.sleep(60)  # killed here


asyncio.run(main(sys.argv[1]))
