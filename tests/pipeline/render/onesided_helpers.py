"""Analytic reference for the open hemisphere (lower half of a sphere, normals inward)."""

from __future__ import annotations

import numpy as np

from online.camera import look_at
from pipeline.render.common import pixel_dirs_cam


def bowl_cameras(n_px: int, fov_deg: float = 50.0):
    """Cameras on the open side (above, oblique: the near wall's outside is in view) and one
    from below (the closed side, all behind). Returns K (3, 3, 3), T (3, 4, 4)."""
    from online.camera import intrinsics_from_fov

    eyes = [(1.1, 0.35, 1.0), (-0.6, -1.0, 0.9), (0.4, 0.9, -1.4)]
    T = np.stack([look_at(np.array(e), np.array([0.0, 0.0, -0.2])) for e in eyes])
    K = np.broadcast_to(intrinsics_from_fov(n_px, n_px, fov_deg), (len(eyes), 3, 3)).copy()
    return K, T


def sphere_roots(K, T, n_px: int, radius: float):
    """Near and far ray parameters (z-depth) of every pixel ray with the full sphere, NaN if
    missed, and the world points of both. Returns t_near, t_far (H, W), p_near, p_far (H, W, 3)."""
    d = pixel_dirs_cam(K, n_px, n_px) @ T[:3, :3].T
    o = T[:3, 3]
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * d @ o
    c = o @ o - radius**2
    disc = b * b - 4 * a * c
    sq = np.sqrt(np.where(disc > 0, disc, np.nan))
    t0, t1 = (-b - sq) / (2 * a), (-b + sq) / (2 * a)
    p0, p1 = o + t0[:, None] * d, o + t1[:, None] * d
    shape = (n_px, n_px)
    return t0.reshape(shape), t1.reshape(shape), p0.reshape(*shape, 3), p1.reshape(*shape, 3)


def bowl_reference(K, T, n_px: int, radius: float):
    """One-sided and two-sided (plain first hit) z-depth of the bowl, 0 where nothing.

    One-sided: the near intersection is always seen from outside (a back face for inward
    normals), so only the far one counts, where it lies in the bowl (z <= 0)."""
    t0, t1, p0, p1 = sphere_roots(K, T, n_px, radius)
    far_in = np.nan_to_num(p1[..., 2], nan=1.0) <= 0
    near_in = np.nan_to_num(p0[..., 2], nan=1.0) <= 0
    one = np.where(far_in, t1, 0.0)
    two = np.where(near_in, t0, one)
    return np.nan_to_num(one), np.nan_to_num(two)
