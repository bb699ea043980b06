"""Analytic ray casting of ellipsoids with NumPy alone (no Open3D: for the GPU checks, whose
machine lacks it). Same conventions as :mod:`online.raycast.onesided`: ``d`` has camera-frame
z = 1, so ``t`` is the z-depth."""

from __future__ import annotations

import numpy as np

from online.camera import camera_rays, intrinsics_from_fov
from online.raycast.meshes import pattern_colors, sphere_poses
from online.sequences.frame import Frame
from online.views import ViewSet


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


def ellipsoid_frame(
    ellipsoids, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int
) -> Frame:
    """One mapping frame of several ellipsoids [(centre, radii), ...]: the nearest hit per
    pixel; instance id k + 1 for ellipsoid k (0 = nothing)."""
    o, d = camera_rays(K, T_world_cam, width, height)
    ts = np.stack([ray_ellipsoid(o, d, c, r) for c, r in ellipsoids])  # (E, R)
    k = ts.argmin(0)
    t = ts[k, np.arange(len(k))]
    hit = np.isfinite(t)
    color = np.zeros((len(t), 3), np.float32)
    color[hit] = pattern_colors(o[hit] + t[hit, None] * d[hit])
    depth = np.where(hit, t, 0.0).astype(np.float32)
    inst = np.where(hit, k + 1, 0)
    return Frame(
        color.reshape(height, width, 3),
        depth.reshape(height, width),
        inst.reshape(height, width),
        np.asarray(K, np.float64),
        np.asarray(T_world_cam, np.float64),
    )
