"""online.views: the per-object views file, written chunk by chunk in threads."""

from __future__ import annotations

import zlib

import h5py
import numpy as np
import pytest

from online.views import ViewSet, chunk_bytes, read_views, to_uint8, write_views


def _views(n=3, H=5, W=7, seed=0) -> ViewSet:
    rng = np.random.default_rng(seed)
    mask = rng.random((n, H, W)) < 0.4
    depth = np.where(mask, rng.uniform(0.2, 3.0, (n, H, W)), 0.0).astype(np.float32)
    K = np.tile(np.array([[50.0, 0, 3], [0, 50.0, 2], [0, 0, 1]]), (n, 1, 1))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = rng.normal(size=(n, 3))
    color = rng.random((n, H, W, 3)).astype(np.float32)
    return ViewSet(color, depth, mask, K, T, meta={"backend": "test", "extra": {"a": 1}})


@pytest.mark.parametrize("threads", [1, 3])
@pytest.mark.parametrize("level", [0, 4])
def test_round_trip_is_exact(tmp_path, threads, level):
    v = _views()
    write_views(tmp_path / "v.h5", v, compression=level, threads=threads)
    back = read_views(tmp_path / "v.h5")
    assert np.array_equal(back.depth, v.depth)  # float32 bit for bit through shuffle + deflate
    assert np.array_equal(back.mask, v.mask)
    assert np.array_equal(np.round(back.color * 255).astype(np.uint8), to_uint8(v.color))
    assert np.array_equal(back.K, v.K) and np.array_equal(back.T_world_cam, v.T_world_cam)
    assert back.meta["backend"] == "test"
    sub = read_views(tmp_path / "v.h5", [2])
    assert np.array_equal(sub.depth[0], v.depth[2])
    assert [p.name for p in tmp_path.iterdir()] == ["v.h5"]  # nothing temporary left


def test_chunks_are_what_hdf5s_own_filters_store(tmp_path):
    """Decompressed, our chunks are byte for byte HDF5's shuffle output, and h5py reports the
    datasets as gzip + shuffle, one view per chunk."""
    v = _views(n=2, H=6, W=9)
    ours = tmp_path / "ours.h5"
    write_views(ours, v, compression=4)
    ref = tmp_path / "ref.h5"
    with h5py.File(ref, "w") as f:
        f.create_dataset(
            "depth",
            data=v.depth,
            chunks=(1, 6, 9),
            compression="gzip",
            compression_opts=4,
            shuffle=True,
        )
    with h5py.File(ours, "r") as a, h5py.File(ref, "r") as b:
        d = a["depth"]
        assert d.compression == "gzip" and d.shuffle and d.chunks == (1, 6, 9)
        for i in range(2):
            _, ca = d.id.read_direct_chunk((i, 0, 0))
            _, cb = b["depth"].id.read_direct_chunk((i, 0, 0))
            assert zlib.decompress(ca) == zlib.decompress(cb)
    # worked by hand: two float32 1.0 = 00 00 80 3f → planes 00 00 | 00 00 | 80 80 | 3f 3f
    assert zlib.decompress(chunk_bytes(np.ones(2, np.float32), 1)) == bytes.fromhex(
        "0000000080803f3f"
    )


def test_bad_compression_level_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        write_views(tmp_path / "v.h5", _views(), compression=11)
    assert list(tmp_path.iterdir()) == []


def test_uint8_colour_views_read_write_and_pool_alike(tmp_path):
    """``read_views(..., uint8_color=True)`` keeps the stored bytes (4× less memory): writing it
    back gives the same file content, and the fit's ray pool built from it equals the pool of
    the float read, array for array."""
    from online.model.sampling import RayPool

    v = _views(n=4, H=9, W=11)
    write_views(tmp_path / "v.h5", v)
    f32, u8 = read_views(tmp_path / "v.h5"), read_views(tmp_path / "v.h5", uint8_color=True)
    assert u8.color.dtype == np.uint8 and u8.color.nbytes * 4 == f32.color.nbytes
    assert np.array_equal(u8.color, to_uint8(v.color))
    for i in range(4):
        assert np.array_equal(u8.color_u8(i), f32.color_u8(i))
        np.testing.assert_allclose(u8.color_float(i), f32.color[i], atol=0)
    write_views(tmp_path / "again.h5", u8)
    assert np.array_equal(read_views(tmp_path / "again.h5", uint8_color=True).color, u8.color)
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    a, b = RayPool(f32, lo, hi), RayPool(u8, lo, hi)
    for name in ("obj_view", "obj_pix", "obj_color", "obj_depth", "free_pix"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    with pytest.raises(ValueError, match="int32"):
        ViewSet(
            np.zeros((1, 2, 2, 3), np.int32),
            np.zeros((1, 2, 2), np.float32),
            np.zeros((1, 2, 2), bool),
            np.eye(3)[None],
            np.eye(4)[None],
        )
