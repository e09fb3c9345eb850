"""glovelabel.shards.find (and glovelabel.manifest): files, folders and manifests to shard files."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from shard_helpers import make_frames, make_meta, write_shard

from glovelabel.errors import InputError, ShardError
from glovelabel.shards import Status, expand_shard_paths, find_shards, partial_path


def test_manifest_and_load_shards(tmp_path):
    from glovelabel.manifest import MANIFEST_NAME, build_manifest, expand_shard_paths, load_shards, write_manifest

    ds = tmp_path / "ds"
    (ds / "sub").mkdir(parents=True)
    write_shard(ds / "b.h5", make_frames(2), statuses=[Status.ACCEPTED, Status.REJECTED])
    write_shard(ds / "sub" / "a.h5", make_frames(3))
    partial_path(ds / "c.h5").write_bytes(b"left by a killed ingest")
    # a folder holding a killed writer's partial file is not a complete set
    with pytest.raises(ShardError, match="incomplete shard set: .*c.h5.partial: a shard still being written"):
        load_shards(ds)
    shards = load_shards(ds, allow_incomplete=True)
    partial_path(ds / "c.h5").unlink()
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


def _named(tmp_path, rec):
    return write_shard(tmp_path / f"{rec}.h5", make_frames(1), shard_meta=replace(make_meta(), recording_id=rec))


def test_find_shards_keeps_the_order_given_and_names_each_file_once(tmp_path):
    (tmp_path / "d" / "sub").mkdir(parents=True)
    b = _named(tmp_path / "d", "b")
    a = _named(tmp_path / "d" / "sub", "a")
    z = _named(tmp_path, "z")
    partial_path(tmp_path / "d" / "c.h5").write_bytes(b"left by a killed writer")
    (tmp_path / "d" / "notes.txt").write_text("not a shard")
    # a folder gives its *.h5 sorted by path (no *.partial, but the set is then incomplete); a file
    # given twice comes once, first place
    with pytest.raises(ShardError, match="incomplete shard set"):
        find_shards([z, tmp_path / "d", b])
    assert find_shards([z, tmp_path / "d", b], allow_incomplete=True) == [z, b, a]
    partial_path(tmp_path / "d" / "c.h5").unlink()
    assert find_shards([z, tmp_path / "d", b]) == [z, b, a]
    assert find_shards([tmp_path / "d" / ".." / "z.h5", z]) == [tmp_path / "d" / ".." / "z.h5"]
    assert expand_shard_paths([z, tmp_path / "d"]) == [b, a, z]  # sorted by path
    # a file is taken as given: opening it says what is wrong with it
    partial_path(tmp_path / "d" / "c.h5").write_bytes(b"left by a killed writer")
    assert find_shards([partial_path(tmp_path / "d" / "c.h5")]) == [partial_path(tmp_path / "d" / "c.h5")]


def test_find_shards_reads_manifests(tmp_path):
    from glovelabel.manifest import write_manifest

    (tmp_path / "ds").mkdir()
    paths = [_named(tmp_path / "ds", r) for r in ("a", "b", "c")]
    out = write_manifest(tmp_path / "ds")
    assert find_shards([out]) == paths
    doc = json.loads(out.read_text())
    doc["shards"] = [e for e in doc["shards"] if e["recording_id"] != "b"][::-1]  # a subset, in its own order
    sub = tmp_path / "subset.json"
    sub.write_text(json.dumps({**doc, "shards": [{**e, "file": f"ds/{e['file']}"} for e in doc["shards"]]}))
    assert find_shards([sub]) == [paths[2], paths[0]]
    assert find_shards([sub, out]) == [paths[2], paths[0], paths[1]]


def test_find_shards_errors_name_the_path(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ShardError, match="empty: no shards found \\(no \\*.h5 shards in this folder or below\\)"):
        find_shards([tmp_path / "empty"])
    with pytest.raises(ShardError, match="nope.h5: no such shard, directory or manifest"):
        find_shards([tmp_path / "nope.h5"])
    with pytest.raises(ShardError, match="^no shards given$"):
        find_shards([])
    (tmp_path / "other.json").write_text('{"schema": "something.else"}')
    with pytest.raises(InputError, match="other.json: not a shard manifest"):
        find_shards([tmp_path / "other.json"])
    (tmp_path / "future.json").write_text('{"schema": "glovelabel.seg.manifest", "schema_version": 99}')
    with pytest.raises(InputError, match="schema_version 99 is newer"):
        find_shards([tmp_path / "future.json"])
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(InputError, match="broken.json: cannot read manifest"):
        find_shards([tmp_path / "broken.json"])
