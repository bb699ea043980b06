"""Per-ray loops of the ray-cast backend, compiled with numba when it is installed.

Each function has the same meaning with and without numba (the plain-numpy versions are in
:mod:`pipeline.render.raycast_backend`); numba only fuses the passes over the rays. Compiled code is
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
    t,
    prim,
    uv,
    rays,
    face_colors,
    face_vnormals,
    forward,
    ambient,
    headlight,
    rows,
    start,
    offsets,
    color,
    depth,
    mask,
):  # pragma: no cover - compiled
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


def _cover_front_boxes(
    vertices,
    faces,
    normals,
    offset,
    scale,
    cam,
    R_cw,
    t_cw,
    fx,
    fy,
    cx,
    cy,
    width,
    height,
    pad,
    out,
):  # pragma: no cover - compiled
    """out[y, x] = True for every pixel centre (x, y) within ``pad`` px of the 2-D bounding box
    of the projection of a face seen from its front.

    Face f (normals (F, 3) n_f, offset (F,) n_f · v0, scale (F,) its rounding scale) is front
    from camera centre cam when ``n_f · v0 − n_f · cam ≤ 10⁻⁶ · scale_f · (1 + |cam|)``.
    Vertices project as ``p = R_cw v + t_cw``, ``(u, v) = (fx p_x / p_z + cx, fy p_y / p_z + cy)``.
    A ray through pixel centre q can only hit f if q lies in f's projected triangle, hence in
    its box, so the marked pixels hold every front hit. Valid only while every front face lies
    in front of the camera: returns False (the caller falls back) when one does not.
    """
    nv = vertices.shape[0]
    uv = np.empty((nv, 2))
    z = np.empty(nv)
    for i in range(nv):
        p0 = R_cw[0, 0] * vertices[i, 0] + R_cw[0, 1] * vertices[i, 1] + R_cw[0, 2] * vertices[i, 2]
        p1 = R_cw[1, 0] * vertices[i, 0] + R_cw[1, 1] * vertices[i, 1] + R_cw[1, 2] * vertices[i, 2]
        p2 = R_cw[2, 0] * vertices[i, 0] + R_cw[2, 1] * vertices[i, 1] + R_cw[2, 2] * vertices[i, 2]
        p0, p1, p2 = p0 + t_cw[0], p1 + t_cw[1], p2 + t_cw[2]
        z[i] = p2
        if p2 > 1e-9:
            uv[i, 0] = fx * p0 / p2 + cx
            uv[i, 1] = fy * p1 / p2 + cy
    tol = 1e-6 * (1.0 + np.sqrt(cam[0] * cam[0] + cam[1] * cam[1] + cam[2] * cam[2]))
    for f in range(faces.shape[0]):
        side = offset[f] - (
            normals[f, 0] * cam[0] + normals[f, 1] * cam[1] + normals[f, 2] * cam[2]
        )
        if side > tol * scale[f]:
            continue  # seen from behind
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if z[a] <= 1e-9 or z[b] <= 1e-9 or z[c] <= 1e-9:
            return False
        u0 = min(uv[a, 0], min(uv[b, 0], uv[c, 0])) - pad
        u1 = max(uv[a, 0], max(uv[b, 0], uv[c, 0])) + pad
        v0 = min(uv[a, 1], min(uv[b, 1], uv[c, 1])) - pad
        v1 = max(uv[a, 1], max(uv[b, 1], uv[c, 1])) + pad
        if u1 < 0.0 or v1 < 0.0 or u0 > width - 1 or v0 > height - 1:
            continue
        x0, x1 = max(int(np.ceil(u0)), 0), min(int(np.floor(u1)), width - 1)
        y0, y1 = max(int(np.ceil(v0)), 0), min(int(np.floor(v1)), height - 1)
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                out[y, x] = True
    return True


def _mask_runs(mask):  # pragma: no cover - compiled
    """Runs of True pixels of mask (H, W): rows, start, stop (n,) int64, row-major order."""
    n = 0
    for y in range(mask.shape[0]):
        prev = False
        for x in range(mask.shape[1]):
            if mask[y, x] and not prev:
                n += 1
            prev = mask[y, x]
    rows = np.empty(n, np.int64)
    start = np.empty(n, np.int64)
    stop = np.empty(n, np.int64)
    i = 0
    for y in range(mask.shape[0]):
        prev = False
        for x in range(mask.shape[1]):
            m = mask[y, x]
            if m and not prev:
                rows[i], start[i] = y, x
            if prev and not m:
                stop[i] = x
                i += 1
            prev = m
        if prev:
            stop[i] = mask.shape[1]
            i += 1
    return rows, start, stop


def _quantize_hits(scratch, mask, out, background):  # pragma: no cover - compiled
    """out[y, x] = uint8 colour of scratch[y, x] where mask, as ``online.views.to_uint8``:
    floor(clip(c · 255, 0, 255) + 0.5) in float32; then scratch[y, x] = background."""
    for y in range(mask.shape[0]):
        for x in range(mask.shape[1]):
            if not mask[y, x]:
                continue
            for k in range(3):
                v = np.float32(scratch[y, x, k]) * np.float32(255.0)
                v = min(max(v, np.float32(0.0)), np.float32(255.0)) + np.float32(0.5)
                out[y, x, k] = np.uint8(v)
                scratch[y, x, k] = background[k]


if AVAILABLE:
    quantize_hits = _jit(_quantize_hits)
    make_rays = _jit(_make_rays)
    back_faces = _jit(_back_faces)
    write_hits = _jit(_write_hits)
    cover_front_boxes = _jit(_cover_front_boxes)
    mask_runs = _jit(_mask_runs)
else:  # pragma: no cover
    make_rays = back_faces = write_hits = cover_front_boxes = mask_runs = quantize_hits = None
