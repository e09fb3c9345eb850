"""glovelabel.shards.find (and glovelabel.manifest): files, folders and manifests to shard files."""

from __future__ import annotations

import pytest
from shard_helpers import make_frames, write_shard

from glovelabel.errors import ShardError
from glovelabel.shards import Status, partial_path


def test_manifest_and_load_shards(tmp_path):
    from glovelabel.manifest import MANIFEST_NAME, build_manifest, expand_shard_paths, load_shards, write_manifest

    ds = tmp_path / "ds"
    (ds / "sub").mkdir(parents=True)
    write_shard(ds / "b.h5", make_frames(2), statuses=[Status.ACCEPTED, Status.REJECTED])
    write_shard(ds / "sub" / "a.h5", make_frames(3))
    partial_path(ds / "c.h5").write_bytes(b"left by a killed ingest")
    shards = load_shards(ds)
    assert [s.path.name for s in shards] == ["b.h5", "a.h5"]  # sorted by path: ds/b.h5 < ds/sub/a.h5
    m = build_manifest([s.path for s in shards], root=ds, sha256=True)
    assert [e["file"] for e in m["shards"]] == ["b.h5", "sub/a.h5"]
    assert m["totals"]["frames"] == 5 and m["totals"]["status"]["accepted"] == 1
    assert m["shards"][0]["subject_id"] == "alice" and len(m["shards"][0]["sha256"]) == 64
    out = write_manifest(ds)
    assert out == ds / MANIFEST_NAME
    # The manifest file names exactly its shards; the directory names all of them.
    write_shard(ds / "extra.h5", make_frames(1))
    assert [p.name for p in expand_shard_paths([out])] == ["b.h5", "a.h5"]
    assert [p.name for p in expand_shard_paths([ds])] == ["b.h5", "extra.h5", "a.h5"]
    assert [p.name for p in expand_shard_paths([out, ds / "extra.h5", ds / "b.h5"])] == ["b.h5", "extra.h5", "a.h5"]
    (ds / "b.h5").unlink()
    with pytest.raises(ShardError, match="listed in .*manifest.json but missing"):
        load_shards(out)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ShardError, match="no shards"):
        load_shards(tmp_path / "empty")
    with pytest.raises(ShardError, match="no such"):
        load_shards([tmp_path / "nope"])
