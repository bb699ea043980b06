"""Per-ray loops of the ray-cast backend, compiled with numba when it is installed.

Each function has the same meaning with and without numba (the plain-numpy versions are in
:mod:`pipeline.render.raycast`); numba only fuses the passes over the rays. Compiled code is
cached on disk (``cache=True``), so only the first process on a machine pays the compile.
"""

from __future__ import annotations

import numpy as np

try:  # optional speed-up: the ray-cast backend falls back to numpy without it
    import numba

    _jit = numba.njit(cache=True, nogil=True)
except ImportError:  # pragma: no cover - exercised where numba is missing
    numba = None
    _jit = None

AVAILABLE = numba is not None


def _make_rays(o, a, b, c, rows, start, offsets, out):  # pragma: no cover - compiled
    """out[j] = (o, u·a + v·b + c) for the pixels (u, v) of the row spans, in order."""
    for i in range(rows.shape[0]):
        v = rows[i]
        for j in range(offsets[i], offsets[i + 1]):
            u = start[i] + j - offsets[i]
            for k in range(3):
                out[j, k] = o[k]
                out[j, 3 + k] = u * a[k] + v * b[k] + c[k]


def _back_faces(prim, rays, face_normals, back):  # pragma: no cover - compiled
    """back[j] = hit j sees its face from behind: n_f · d > 0."""
    for j in range(prim.shape[0]):
        p = prim[j]
        if p < 0:
            back[j] = False
        else:
            s = 0.0
            for k in range(3):
                s += face_normals[p, k] * rays[j, 3 + k]
            back[j] = s > 0.0


def _write_hits(
    t, prim, uv, rays, face_colors, face_vnormals, forward, ambient, headlight,
    rows, start, offsets, color, depth, mask,
):  # pragma: no cover - compiled  # fmt: skip
    """Write mask, depth and colour of every hit of the row spans' rays into the view arrays.

    albedo = (1 − u − v)·c0 + u·c1 + v·c2; headlight: · (a + (1 − a)·max(0, −n·f)·[n·d < 0]).
    """
    for i in range(rows.shape[0]):
        y = rows[i]
        for j in range(offsets[i], offsets[i + 1]):
            x = start[i] + j - offsets[i]
            p = prim[j]
            if p < 0:
                continue
            mask[y, x] = True
            depth[y, x] = t[j]
            bu, bv = uv[j, 0], uv[j, 1]
            b0 = 1.0 - bu - bv
            shade = 1.0
            if headlight:
                n0 = (
                    b0 * face_vnormals[p, 0, 0]
                    + bu * face_vnormals[p, 1, 0]
                    + bv * face_vnormals[p, 2, 0]
                )
                n1 = (
                    b0 * face_vnormals[p, 0, 1]
                    + bu * face_vnormals[p, 1, 1]
                    + bv * face_vnormals[p, 2, 1]
                )
                n2 = (
                    b0 * face_vnormals[p, 0, 2]
                    + bu * face_vnormals[p, 1, 2]
                    + bv * face_vnormals[p, 2, 2]
                )
                norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
                if norm < 1e-12:
                    norm = 1e-12
                cos_l = -(n0 * forward[0] + n1 * forward[1] + n2 * forward[2]) / norm
                facing = (n0 * rays[j, 3] + n1 * rays[j, 4] + n2 * rays[j, 5]) < 0.0
                lit = cos_l if (cos_l > 0.0 and facing) else 0.0
                shade = ambient + (1.0 - ambient) * lit
            for k in range(3):
                alb = (
                    b0 * face_colors[p, 0, k]
                    + bu * face_colors[p, 1, k]
                    + bv * face_colors[p, 2, k]
                )
                color[y, x, k] = alb * shade


if AVAILABLE:
    make_rays = _jit(_make_rays)
    back_faces = _jit(_back_faces)
    write_hits = _jit(_write_hits)
else:  # pragma: no cover
    make_rays = back_faces = write_hits = None
