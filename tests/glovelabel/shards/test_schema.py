"""glovelabel.shards.schema: status names and codes, file names, metadata attributes round trip."""

from __future__ import annotations

import h5py
import pytest
from shard_helpers import make_frames, make_meta, write_shard

from glovelabel.shards import SCHEMA, SCHEMA_VERSION, Status, open_shard, shard_name


def test_status_parsing_and_shard_name():
    assert Status.parse_list("accepted, edited,accepted") == [Status.ACCEPTED, Status.EDITED]
    with pytest.raises(ValueError, match="unknown status"):
        Status.parse("maybe")
    assert shard_name("rec01", 7) == "rec01-00007.h5"


def test_meta_round_trip(tmp_path):
    want = make_meta()  # the same meta is written and expected (its `created` is set once, here)
    p = write_shard(tmp_path / "s.h5", make_frames(2), shard_meta=want)
    m = open_shard(p).meta
    for name in ("recording_id", "subject_id", "source_file", "source_sha256", "intrinsics", "depth_unit_m",
                 "depth_range_m", "colour_model", "params", "tool_version", "created", "height", "width",
                 "segment_index", "source_frame_range"):
        assert getattr(m, name) == getattr(want, name), name
    with h5py.File(p) as f:
        assert f.attrs["schema"] == SCHEMA and int(f.attrs["schema_version"]) == SCHEMA_VERSION
        assert int(f.attrs["complete"]) == 1
