"""glovelabel.shards.codecs: deflate chunks any HDF5 reader reads, JPEG from I420 planes, video range."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from shard_helpers import H, W, make_frames, make_meta

from glovelabel.errors import ShardError
from glovelabel.shards import DEFAULT_COMPRESSION, FrameEncoder, ShardWriter, validate_shard


def test_default_deflate_chunks_are_plain_zlib_one_frame_each(tmp_path):
    """The writer compresses chunks itself; they must be what HDF5's own deflate filter reads."""
    import zlib

    assert DEFAULT_COMPRESSION == "deflate"
    frames = make_frames(3)
    p = tmp_path / "s.h5"
    with ShardWriter(p, make_meta()) as w:
        for k, (d, lab, c) in enumerate(frames):
            w.append(d, lab, c, 10 + k, 0.0)
    with h5py.File(p) as f:  # plain h5py, no glovelabel code on the read side
        dd, ll = f["depth"], f["labels"]
        assert dd.compression == "gzip" and not dd.shuffle and dd.chunks == (1, H, W)
        for k, (d, lab, _) in enumerate(frames):
            np.testing.assert_array_equal(ll[k], lab)
            raw = dd[k]
            assert raw.dtype == np.uint16 and np.array_equal(raw == 0, np.isnan(d))
            mask, chunk = dd.id.read_direct_chunk((k, 0, 0))
            assert mask == 0 and np.array_equal(np.frombuffer(zlib.decompress(chunk), np.uint16).reshape(H, W), raw)
            assert len(chunk) < raw.nbytes
    assert validate_shard(p) == []


def test_review_jpeg_from_i420_planes_or_rgb_fallback(tmp_path):
    import cv2

    import glovelabel.shards.codecs as codecs

    d, lab, rgb = make_frames(1, seed=4)[0]
    rgb = cv2.GaussianBlur(rgb, (9, 9), 3)  # camera-like content, so the JPEG error is small
    i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
    rgb = cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)  # the colour as a reader would give it
    enc = FrameEncoder(*d.shape)
    e = enc.encode(d, lab, rgb, 0, 0.0, color_i420=i420)
    assert codecs.encode_jpeg_i420(i420) is not None
    assert cv2.PSNR(codecs.decode_jpeg(e.color), rgb) > 35
    bad = enc.encode(d, lab, rgb, 0, 0.0, color_i420=i420[:-2])  # wrong layout: encoded from RGB
    assert np.array_equal(bad.color, codecs.encode_jpeg(rgb))
    # the planes alone (a reader with color_rgb off): the same JPEG
    assert np.array_equal(enc.encode(d, lab, None, 0, 0.0, color_i420=i420).color, e.color)
    with pytest.raises(ShardError, match="colour must be"):
        enc.encode(d, lab, None, 0, 0.0, color_i420=i420[:-2])


def test_video_to_full_range_matches_the_bt601_formula():
    import glovelabel.shards.codecs as codecs

    v = np.arange(256, dtype=np.uint8)
    i420 = np.tile(v, (6, 1))  # 4 rows of Y, 2 rows of chroma, every value in each
    y, cu, cv = codecs._full_range(i420[:4], i420[4:5], i420[5:])
    assert np.array_equal(cu, cv)
    c = cu
    want_y = np.clip(np.round((v - 16.0) * 255 / 219), 0, 255)
    want_c = np.clip(np.round((v - 128.0) * 255 / 224 + 128), 0, 255)
    assert np.array_equal(y[0], want_y) and np.array_equal(c[0], want_c)
