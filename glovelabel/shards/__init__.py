"""HDF5 segmentation shards (schema ``glovelabel.seg`` v1): writer, lazy reader, validator and
the one way to find shards.

One shard holds one recording segment: per frame depth (uint16 in ``depth_unit_m`` steps,
0 = invalid), labels (uint8: 0 background, 1 left, 2 right), the colour image (JPEG bytes or
raw RGB), review status, source frame index and timestamp. Every per-frame dataset is chunked
one frame per chunk, so reading frame k decompresses only frame k. The layout is documented
in ``docs/formats/seg-shard.md``.

A shard is written to ``<path>.partial`` with root attribute ``complete = 0``; only
:meth:`ShardWriter.close` sets ``complete = 1`` and renames it to ``<path>``. A killed writer
therefore leaves at most a ``*.partial`` file that readers refuse.

Modules: :mod:`.schema` (names, versions, :class:`Status`, :class:`ShardMeta`), :mod:`.codecs`
(depth, deflate, JPEG), :mod:`.flush` (background sync), :mod:`.encode` (:class:`FrameEncoder`),
:mod:`.writer` (:class:`ShardWriter`), :mod:`.reader` (:class:`Shard`, :func:`open_shard`),
:mod:`.validate` (:func:`validate_shard`), :mod:`.find` (:func:`find_shards`, manifests).
Import from ``glovelabel.shards``; the submodules import each other directly.
"""

from glovelabel.shards.codecs import decode_jpeg, depth_to_raw, encode_jpeg, encode_jpeg_i420
from glovelabel.shards.edit import ReviewChanges, read_auto_labels, read_review_extras, rewrite_shard
from glovelabel.shards.encode import EncodedFrame, FrameEncoder
from glovelabel.shards.find import expand_shard_paths, find_shards, load_shards, read_manifest, shards_in_folder
from glovelabel.shards.reader import Shard, open_shard
from glovelabel.shards.schema import (
    CLASS_NAMES,
    COLOR_FORMATS,
    COMPRESSIONS,
    DEFAULT_COMPRESSION,
    DEFAULT_JPEG_QUALITY,
    DIRECT_COMPRESSIONS,
    LABEL_VALUES,
    MANIFEST_NAME,
    MANIFEST_SCHEMA,
    MANIFEST_VERSION,
    PARTIAL_SUFFIX,
    SCHEMA,
    SCHEMA_VERSION,
    ShardMeta,
    Status,
    partial_path,
    shard_name,
)
from glovelabel.shards.validate import validate_shard
from glovelabel.shards.writer import ShardWriter

__all__ = [
    "CLASS_NAMES", "COLOR_FORMATS", "COMPRESSIONS", "DEFAULT_COMPRESSION", "DEFAULT_JPEG_QUALITY",
    "DIRECT_COMPRESSIONS", "LABEL_VALUES", "MANIFEST_NAME", "MANIFEST_SCHEMA", "MANIFEST_VERSION",
    "PARTIAL_SUFFIX", "SCHEMA", "SCHEMA_VERSION", "EncodedFrame", "ReviewChanges", "FrameEncoder", "Shard", "ShardMeta",
    "ShardWriter", "Status", "decode_jpeg", "depth_to_raw", "encode_jpeg", "encode_jpeg_i420",
    "expand_shard_paths", "find_shards", "load_shards", "open_shard", "partial_path", "read_auto_labels", "read_manifest", "read_review_extras", "rewrite_shard",
    "shard_name", "shards_in_folder", "validate_shard",
]
