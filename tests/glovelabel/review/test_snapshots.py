"""Snapshots of the main screen (pytest-textual-snapshot; update with --snapshot-update and
look at the SVGs under __snapshots__ before committing them)."""

import pytest

pytest.importorskip("pytest_textual_snapshot")

from glovelabel.review.app import make_app  # noqa: E402
from glovelabel.review.session import ReviewSession  # noqa: E402


@pytest.mark.parametrize("keys", [(), ("v", "v"), ("x", "3", "o")], ids=["colour", "labels-only", "rejected-outline"])
def test_main_screen(snap_compare, shard, keys):
    s = ReviewSession([shard], fsync=False)
    try:
        assert snap_compare(make_app(s), press=list(keys), terminal_size=(120, 40))
    finally:
        s.close(merge=False)
