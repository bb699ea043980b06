"""Four turntable views of a mesh with the project's ray caster
(:func:`online.raycast.render_mesh`): the report's pictures of mapped objects and of priors."""

from __future__ import annotations

import numpy as np

from online.camera import intrinsics_from_fov, look_at
from online.raycast import render_mesh

TURNTABLE_AZIMUTHS = (-90.0, 0.0, 90.0, 180.0)
"""Degrees around the scene's up axis (+z) of the turntable cameras; −90° looks from −y."""


def turntable(mesh, size: int = 160, elevation: float = 30.0, bounds=None) -> np.ndarray:
    """(size, 4·size, 3) uint8: the mesh from :data:`TURNTABLE_AZIMUTHS` around the centre of
    its box (or of ``bounds``, (2, 3) [min, max]: the same cameras for two meshes),
    ``elevation`` degrees above the horizon, that box's bounding sphere filling the view; shaded
    by ``0.35 + 0.65 |n · d|`` (n the face normal of the hit, d the ray direction)."""

    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    col = _vertex_colors(mesh)
    lo, hi = np.asarray(mesh.bounds if bounds is None else bounds, np.float64)
    c, rad = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    K = intrinsics_from_fov(size, size, 50.0)
    el = np.radians(elevation)
    dist = rad / np.sin(np.radians(25.0))
    poses = np.stack(
        [
            look_at(
                c + dist * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)]), c
            )
            for a in np.radians(TURNTABLE_AZIMUTHS)
        ]
    )
    views = render_mesh(v, f, col, K, poses)
    tiles = []
    for i in range(len(poses)):
        shade = _depth_shading(views.depth[i], K)
        im = views.color_float(i) * shade[..., None]
        tiles.append(np.where(views.mask[i][..., None], im, 0.93))
    return np.clip(np.round(np.concatenate(tiles, 1) * 255), 0, 255).astype(np.uint8)


def _depth_shading(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) ``0.35 + 0.65 |n · d|`` of the normals of the back-projected depth."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(depth)], -1)
    p = d * depth[..., None]
    n = np.cross(np.gradient(p, axis=1), np.gradient(p, axis=0))
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return 0.35 + 0.65 * np.abs((n * dn).sum(-1))


def _vertex_colors(mesh) -> np.ndarray:
    vis = mesh.visual if mesh.visual.kind != "texture" else mesh.visual.to_color()
    vc = getattr(vis, "vertex_colors", None)
    if vc is None or len(vc) != len(mesh.vertices):
        return np.full((len(mesh.vertices), 3), 0.7, np.float32)
    return np.asarray(vc, np.float32)[:, :3] / 255.0
