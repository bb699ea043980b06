"""Exact RGB-D views of a triangle mesh by ray casting (Open3D ``RaycastingScene``).

A small stand-in for the render stage, used by the tests and benchmarks of the model: cameras
on a sphere around the mesh look at its centre; depth is exact z-depth; colour is the vertex
colour interpolated barycentrically (or a smooth position-based pattern when the mesh has none);
faces are one-sided like the paper's renders: a ray that hits a back face (normal · d > 0)
continues through it. :func:`ellipsoid_views` renders an analytic ellipsoid exactly with
NumPy alone (no Open3D: for the GPU checks, whose machine lacks it).
"""

from __future__ import annotations

import numpy as np

from online.camera import camera_rays, intrinsics_from_fov, look_at
from online.views import ViewSet

__all__ = [
    "pattern_colors", "sphere_poses", "raycast_views", "render_mesh", "cast_one_sided",
    "ellipsoid_views", "ray_ellipsoid", "ellipsoid_frame",
]  # fmt: skip


def pattern_colors(points: np.ndarray, period: float = 0.05) -> np.ndarray:
    """A smooth, non-constant colour field: (M, 3) points → (M, 3) float32 in [0.1, 0.9]."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {p.shape}")
    p = p * (2 * np.pi / period)
    c = 0.5 + 0.4 * np.stack([np.sin(p[:, 0]), np.sin(p[:, 1] + 1.0), np.cos(p[:, 2])], -1)
    return c.astype(np.float32)


def sphere_poses(
    center: np.ndarray, radius: float, n: int, seed: int = 0, min_elev_deg: float = -60.0
) -> np.ndarray:
    """``n`` look-at poses on a sphere (Fibonacci directions, seeded jitter). Returns (n, 4, 4)."""
    rng = np.random.default_rng(seed)
    i = np.arange(n) + 0.5
    zmin = np.sin(np.deg2rad(min_elev_deg))
    z = 1 - i / n * (1 - zmin)
    phi = i * np.pi * (3 - np.sqrt(5)) + rng.uniform(0, 2 * np.pi)
    r = np.sqrt(1 - z**2)
    dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)
    c = np.asarray(center, dtype=np.float64)
    return np.stack([look_at(c + radius * d, c) for d in dirs])


def raycast_views(
    vertices: np.ndarray,
    faces: np.ndarray,
    n_views: int = 40,
    size: int = 128,
    fov_deg: float = 50.0,
    colors: np.ndarray | None = None,
    seed: int = 0,
    distance_factor: float = 1.15,
) -> ViewSet:
    """Render ``n_views`` exact views of a mesh.

    Args:
        vertices (V, 3), faces (F, 3) int: the mesh (counter-clockwise = front).
        colors: (V, 3) float in [0, 1] vertex colours (None: :func:`pattern_colors`).
        distance_factor: camera distance = factor · bounding-sphere radius / sin(fov / 2).
    Returns: a :class:`ViewSet` (size × size).
    """

    v = np.asarray(vertices, dtype=np.float32)
    f = np.asarray(faces, dtype=np.uint32)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"need vertices (V, 3) and faces (F > 0, 3), got {v.shape}, {f.shape}")
    col = pattern_colors(v) if colors is None else np.asarray(colors, dtype=np.float32)
    lo, hi = v.min(0).astype(np.float64), v.max(0).astype(np.float64)
    center, rad = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    dist = distance_factor * rad / np.sin(np.deg2rad(fov_deg) / 2)
    poses = sphere_poses(center, dist, n_views, seed)
    K = intrinsics_from_fov(size, size, fov_deg)
    return render_mesh(v, f, col, K, poses)


def render_mesh(
    vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, K: np.ndarray, poses: np.ndarray
) -> ViewSet:
    """Exact one-sided views of a mesh from given cameras (Open3D ``RaycastingScene``).

    Args: vertices (V, 3); faces (F, 3) (counter-clockwise = front); colors (V, 3) float in
    [0, 1]; K (3, 3) for every view (the image size is ``2 · (cx, cy) + 1``); poses (N, 4, 4)
    ``T_world_cam``. Returns a :class:`ViewSet`.
    """
    import open3d as o3d

    v = np.asarray(vertices, dtype=np.float32)
    f = np.asarray(faces, dtype=np.uint32)
    col = np.asarray(colors, dtype=np.float32)
    if col.shape != v.shape or K.shape != (3, 3) or poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"need colors {v.shape}, K (3, 3), poses (N, 4, 4); got {col.shape}, "
                         f"{K.shape}, {poses.shape}")  # fmt: skip
    W, H = int(round(2 * K[0, 2] + 1)), int(round(2 * K[1, 2] + 1))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
    n_views = len(poses)
    color = np.zeros((n_views, H, W, 3), np.float32)
    depth = np.zeros((n_views, H, W), np.float32)
    for i, T in enumerate(poses):
        o, d = camera_rays(K, T, W, H)
        t, prim, uv = cast_one_sided(scene, o, d)
        hit = np.isfinite(t)
        tri = f[prim[hit]]
        b1, b2 = uv[hit, 0:1], uv[hit, 1:2]
        c = (1 - b1 - b2) * col[tri[:, 0]] + b1 * col[tri[:, 1]] + b2 * col[tri[:, 2]]
        depth[i].reshape(-1)[hit] = t[hit]
        color[i].reshape(-1, 3)[hit] = c
    return ViewSet(
        color=np.clip(color, 0, 1),
        depth=depth,
        mask=depth > 0,
        K=np.repeat(np.asarray(K, np.float64)[None], n_views, 0),
        T_world_cam=np.asarray(poses, np.float64),
        meta={"backend": "open3d-raycast"},
    )


def cast_one_sided(scene, o: np.ndarray, d: np.ndarray, max_layers: int = 4):
    """Cast rays (R, 3) origins o, directions d in an Open3D ``RaycastingScene``, passing
    through back faces (n · d ≥ 0) up to ``max_layers`` times.

    Returns: t (R,) (inf: miss), prim (R,) int64 face index, uv (R, 2) barycentrics."""
    import open3d as o3d

    R = len(o)
    t_out = np.full(R, np.inf)
    prim_out = np.zeros(R, np.int64)
    uv_out = np.zeros((R, 2), np.float32)
    t_base = np.zeros(R)
    todo = np.arange(R)
    eps = 1e-5
    for _ in range(max_layers):
        if len(todo) == 0:
            break
        start = o[todo] + d[todo] * t_base[todo, None]
        rays = np.concatenate([start, d[todo]], 1).astype(np.float32)
        ans = scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        n = ans["primitive_normals"].numpy()
        hit = np.isfinite(t)
        front = hit & ((n * d[todo]).sum(1) < 0)
        idx = todo[front]
        t_out[idx] = t_base[idx] + t[front]
        prim_out[idx] = ans["primitive_ids"].numpy()[front]
        uv_out[idx] = ans["primitive_uvs"].numpy()[front]
        back = hit & ~front
        t_base[todo[back]] += t[back] + eps
        todo = todo[back]
    return t_out, prim_out, uv_out


def ray_ellipsoid(o: np.ndarray, d: np.ndarray, center, radii) -> np.ndarray:
    """First hit of rays o + t·d (R, 3) with an axis-aligned ellipsoid: |(o − c + t·d) / r|² = 1,
    the smallest t > 0. Returns t (R,), inf where the ray misses."""
    c, r = np.asarray(center, float), np.asarray(radii, float)
    oo, dd = (o - c) / r, d / r
    a, b, cc = (dd * dd).sum(1), 2 * (oo * dd).sum(1), (oo * oo).sum(1) - 1.0
    disc = b * b - 4 * a * cc
    t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    return np.where(t > 0, t, np.inf)


def ellipsoid_views(center, radii, n_views: int = 40, size: int = 256, seed: int = 0) -> ViewSet:
    """Exact views of an ellipsoid (:func:`ray_ellipsoid`) from cameras around it.

    ``d`` has camera-frame z = 1, so t is the z-depth. Colour: :func:`pattern_colors` at the hit.
    """
    c, r = np.asarray(center, float), np.asarray(radii, float)
    K = intrinsics_from_fov(size, size, 50.0)
    T = sphere_poses(c, 3.2 * r.max() / np.tan(np.deg2rad(25.0)) / 1.6, n_views, seed=seed)
    color = np.zeros((n_views, size, size, 3), np.float32)
    depth = np.zeros((n_views, size, size), np.float32)
    for i in range(n_views):
        o, d = camera_rays(K, T[i], size, size)
        t = ray_ellipsoid(o, d, c, r)
        hit = np.isfinite(t)
        depth[i].reshape(-1)[hit] = t[hit]
        color[i].reshape(-1, 3)[hit] = pattern_colors(o[hit] + t[hit, None] * d[hit])
    mask = depth > 0
    return ViewSet(color, depth, mask, np.repeat(K[None], n_views, 0), T)


def ellipsoid_frame(ellipsoids, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int):
    """One frame of several ellipsoids [(centre, radii), ...]: the nearest hit per pixel.

    Returns color (H, W, 3), depth (H, W) float32, instances (H, W) int64 (k + 1 for
    ellipsoid k, 0 = nothing) — the arguments of ``ObjectMapper.add_frame`` with K, T."""
    o, d = camera_rays(K, T_world_cam, width, height)
    ts = np.stack([ray_ellipsoid(o, d, c, r) for c, r in ellipsoids])  # (E, R)
    k = ts.argmin(0)
    t = ts[k, np.arange(len(k))]
    hit = np.isfinite(t)
    color = np.zeros((len(t), 3), np.float32)
    color[hit] = pattern_colors(o[hit] + t[hit, None] * d[hit])
    depth = np.where(hit, t, 0.0).astype(np.float32)
    inst = np.where(hit, k + 1, 0)
    return (
        color.reshape(height, width, 3),
        depth.reshape(height, width),
        inst.reshape(height, width),
    )
