"""A set of rendered (or captured) RGB-D views of one object, and its HDF5 file.

File layout (one file per object, written by the render stage, read by fit and index):

=================  ================  ===========  =======================================
dataset            shape             dtype        meaning
=================  ================  ===========  =======================================
``color``          (N, H, W, 3)      uint8        colour, 0..255 (``/ 255`` → [0, 1])
``depth``          (N, H, W)         float32      z-depth in metres, 0 where nothing
``mask``           (N, H, W)         uint8        1 where the object is seen
``K``              (N, 3, 3)         float64      intrinsics
``T_world_cam``    (N, 4, 4)         float64      camera-to-world, OpenCV frame
=================  ================  ===========  =======================================

Images are chunked one view per chunk and gzip-compressed. Attributes: ``schema``
(``"priorlib.views/1"``), ``backend`` and any extra metadata given to :func:`write_views`.
"""

from __future__ import annotations

import json
import os
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from online.atomic import atomic_path
from online.errors import InputError
from online.shapes import check_shape

VIEWS_SCHEMA = "priorlib.views/1"


@dataclass
class ViewSet:
    """N views of one object, in the scene's world frame (see :mod:`online.camera`)."""

    color: np.ndarray
    """(N, H, W, 3) float32 in [0, 1], or uint8 0..255 as stored (``read_views(...,
    uint8_color=True)``: 4× less memory; :attr:`color_u8` gives the bytes either way)."""
    depth: np.ndarray
    """(N, H, W) float32 z-depth in metres, 0 where the object is not seen."""
    mask: np.ndarray
    """(N, H, W) bool, True where the object is seen."""
    K: np.ndarray
    """(N, 3, 3) float64 intrinsics."""
    T_world_cam: np.ndarray
    """(N, 4, 4) float64 camera-to-world poses."""
    meta: dict = field(default_factory=dict)
    """Free-form metadata (backend name, timings ...), stored as file attributes."""

    def __post_init__(self) -> None:
        n, H, W, _ = check_shape(self.color, ("N", "H", "W", 3), "color").shape
        if self.color.dtype != np.uint8 and self.color.dtype.kind != "f":
            raise ValueError(f"color must be float in [0, 1] or uint8, got {self.color.dtype}")
        check_shape(self.depth, (n, H, W), "depth")
        check_shape(self.mask, (n, H, W), "mask")
        check_shape(self.K, (n, 3, 3), "K")
        check_shape(self.T_world_cam, (n, 4, 4), "T_world_cam")

    @property
    def n_views(self) -> int:
        return int(self.color.shape[0])

    @property
    def hw(self) -> tuple[int, int]:
        return int(self.color.shape[1]), int(self.color.shape[2])

    def color_u8(self, i: int) -> np.ndarray:
        """View i's colour as (H, W, 3) uint8 (:func:`to_uint8` of a float colour)."""
        c = self.color[i]
        return c if c.dtype == np.uint8 else to_uint8(c)

    def color_float(self, i: int) -> np.ndarray:
        """View i's colour as (H, W, 3) float32 in [0, 1]."""
        c = self.color[i]
        return c.astype(np.float32) / np.float32(255.0) if c.dtype == np.uint8 else c


def to_uint8(color: np.ndarray) -> np.ndarray:
    """Colours in [0, 1] → uint8, rounding to nearest: ``floor(clip(c, 0, 1) · 255 + 0.5)``."""
    x = np.asarray(color, np.float32) * np.float32(255.0)
    np.clip(x, 0.0, 255.0, out=x)
    x += np.float32(0.5)
    return x.astype(np.uint8)


def write_views(path: str | Path, views: ViewSet, compression: int = 4, threads: int = 0) -> None:
    """Write ``views`` to an HDF5 file atomically (temporary name, then rename).

    Each view is one chunk per image dataset, filtered as HDF5's shuffle + deflate would
    (:func:`chunk_bytes`) by ``threads`` threads at once (0 = up to 4, one per core; zlib
    releases the GIL) and stored with ``write_direct_chunk``: any HDF5 reader decodes it.
    """
    import h5py

    if not 0 <= compression <= 9:
        raise ValueError(f"compression must be in 0..9, got {compression}")
    n, H, W = views.depth.shape
    threads = threads or min(4, os.cpu_count() or 1)

    def encode(i: int) -> tuple[bytes, bytes, bytes]:
        return (
            chunk_bytes(views.color_u8(i), compression),
            chunk_bytes(np.asarray(views.depth[i], np.float32), compression),
            chunk_bytes(np.asarray(views.mask[i], np.uint8), compression),
        )

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = VIEWS_SCHEMA
            for k, v in views.meta.items():
                f.attrs[k] = v if isinstance(v, (int, float, str)) else json.dumps(v)
            kw = dict(compression="gzip", compression_opts=compression, shuffle=True)
            dsets = (
                f.create_dataset("color", (n, H, W, 3), np.uint8, chunks=(1, H, W, 3), **kw),
                f.create_dataset("depth", (n, H, W), np.float32, chunks=(1, H, W), **kw),
                f.create_dataset("mask", (n, H, W), np.uint8, chunks=(1, H, W), **kw),
            )
            with ThreadPoolExecutor(threads) as pool:
                for i, chunks in enumerate(pool.map(encode, range(n))):
                    for d, data in zip(dsets, chunks):
                        d.id.write_direct_chunk((i,) + (0,) * (d.ndim - 1), data)
            f.create_dataset("K", data=views.K.astype(np.float64))
            f.create_dataset("T_world_cam", data=views.T_world_cam.astype(np.float64))


def chunk_bytes(a: np.ndarray, level: int) -> bytes:
    """One chunk as HDF5's shuffle then deflate filters store it.

    Shuffle regroups the bytes by significance (byte k of every element, k = 0 … itemsize − 1;
    a no-op for one-byte items); deflate is a zlib stream at ``level``.
    """
    a = np.ascontiguousarray(a)
    if a.itemsize == 1:
        return zlib.compress(a.tobytes(), level)
    u = a.reshape(-1).view(f"<u{a.itemsize}")  # little-endian: byte k = (u >> 8k) & 0xFF
    planes = np.empty((a.itemsize, u.size), np.uint8)
    for k in range(a.itemsize):
        planes[k] = u >> (8 * k)  # assignment keeps the low byte
    return zlib.compress(planes.tobytes(), level)


def read_views(path: str | Path, indices=None, uint8_color: bool = False) -> ViewSet:
    """Read a views file written by :func:`write_views` (optionally only some views); with
    ``uint8_color`` the colours stay the stored bytes (what the fit's ray pool keeps anyway)."""
    import h5py

    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except (OSError, ValueError) as exc:
        raise InputError(path, f"not a readable HDF5 views file ({exc})") from exc
    with f:
        if f.attrs.get("schema") != VIEWS_SCHEMA:
            raise InputError(path, f"not a priorlib views file (schema {f.attrs.get('schema')!r})")
        missing = [k for k in ("color", "depth", "mask", "K", "T_world_cam") if k not in f]
        if missing:
            raise InputError(path, f"views file lacks datasets {missing}")
        sel = slice(None) if indices is None else np.asarray(indices)
        meta = {k: f.attrs[k] for k in f.attrs if k != "schema"}
        color = f["color"][sel]
        return ViewSet(
            color=color if uint8_color else color.astype(np.float32) / 255.0,
            depth=f["depth"][sel].astype(np.float32),
            mask=f["mask"][sel].astype(bool),
            K=f["K"][sel],
            T_world_cam=f["T_world_cam"][sel],
            meta=meta,
        )
