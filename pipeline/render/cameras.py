"""Viewpoints around an object: a seeded shell sampler aimed at the object's centre.

Like BlenderProc's shell sampler: camera centres at distance r from the object centre c, in
directions spread evenly over the elevation band [e_min, e_max] (a Fibonacci spiral with a
seeded random rotation about the up axis and a small seeded jitter), each camera looking at c
with the world up vector pointing up in the image.

The distance keeps the whole bounding sphere (radius ρ) in view: a sphere seen from distance d
subtends a half-angle asin(ρ / d), so it fits in a field of view ``fov`` when
``d >= d_fit = ρ / sin(fov / 2)``; r is drawn uniformly in [radius_min, radius_max] · d_fit.
"""

from __future__ import annotations

import numpy as np

from online.camera import intrinsics_from_fov, look_at
from online.shapes import check_shape

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def fit_distance(radius: float, fov_deg: float) -> float:
    """Distance at which a sphere of ``radius`` just fits in a field of view: ρ / sin(fov / 2)."""
    if radius <= 0:
        raise ValueError(f"radius must be positive, got {radius}")
    return radius / np.sin(np.deg2rad(fov_deg) / 2.0)


def shell_directions(
    n: int, elevation_min_deg: float, elevation_max_deg: float, rng: np.random.Generator
) -> np.ndarray:
    """``n`` unit directions spread over an elevation band, z up.

    Equal-area spiral: ``z_i = sin(e_min) + (i + ½)/n · (sin(e_max) − sin(e_min))``,
    azimuth ``φ_i = i · golden_angle + φ₀`` (φ₀ random), each jittered by a fraction of the
    spacing. Returns: (n, 3) float64.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    z0, z1 = np.sin(np.deg2rad([elevation_min_deg, elevation_max_deg]))
    frac = (np.arange(n) + 0.5 + rng.uniform(-0.25, 0.25, n)) / n
    z = np.clip(z0 + frac * (z1 - z0), -1.0, 1.0)
    phi = np.arange(n) * GOLDEN_ANGLE + rng.uniform(0.0, 2 * np.pi) + rng.normal(0, 0.1, n)
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def _up_basis(up: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose third column is ``up`` (maps the z-up frame onto the world)."""
    up = check_shape(np.asarray(up, dtype=np.float64), (3,), "up")
    n = np.linalg.norm(up)
    if n < 1e-12:
        raise ValueError(f"up must be a non-zero (3,) vector, got {up}")
    z = up / n
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def sample_cameras(
    center: np.ndarray,
    radius: float,
    n_views: int,
    resolution: int,
    fov_deg: float = 50.0,
    seed: int = 0,
    radius_range: tuple[float, float] = (1.1, 1.4),
    elevation_deg: tuple[float, float] = (-90.0, 90.0),
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Seeded cameras around a bounding sphere (``center`` (3,), ``radius``).

    Returns: K (N, 3, 3) float64 (square pixels, centred principal point) and
    T_world_cam (N, 4, 4) float64 (OpenCV frame, looking at ``center``).
    """
    center = np.asarray(center, dtype=np.float64).reshape(-1)
    check_shape(center, (3,), "center")
    rng = np.random.default_rng(seed)
    dirs = shell_directions(n_views, *elevation_deg, rng) @ _up_basis(np.asarray(up)).T
    dist = fit_distance(radius, fov_deg) * rng.uniform(radius_range[0], radius_range[1], n_views)
    eyes = center + dirs * dist[:, None]
    T = np.stack([look_at(e, center, up) for e in eyes])
    K = np.broadcast_to(intrinsics_from_fov(resolution, resolution, fov_deg), (n_views, 3, 3))
    return K.copy(), T


def cameras_for(mesh, cfg) -> tuple[np.ndarray, np.ndarray]:
    """The cameras of :class:`~pipeline.render.render_config.RenderConfig` ``cfg`` for a ``RenderMesh``."""
    return sample_cameras(
        mesh.center,
        max(mesh.radius, 1e-9),
        cfg.views,
        cfg.resolution,
        fov_deg=cfg.fov_deg,
        seed=cfg.seed,
        radius_range=(cfg.radius_min, cfg.radius_max),
        elevation_deg=(cfg.elevation_min_deg, cfg.elevation_max_deg),
        up=cfg.up,
    )
