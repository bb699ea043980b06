"""Views of triangle meshes with the one caster (:mod:`online.raycast.onesided`).

:func:`render_mesh` renders one mesh from given cameras (exact z-depth, vertex colours
interpolated barycentrically, unlit); :func:`raycast_views` from cameras on a sphere around it;
:class:`SceneRenderer` (:func:`scene_frames`) renders several meshes as mapping frames with instance ids (mesh k → id
k + 1). :func:`pattern_colors` is a smooth colour field for meshes without colours.
"""

from __future__ import annotations

import numpy as np

from online.camera import camera_rays, intrinsics_from_fov, look_at
from online.raycast.onesided import OneSidedCaster
from online.sequences.frame import Frame
from online.shapes import check_shape
from online.views import ViewSet

__all__ = [
    "pattern_colors",
    "sphere_poses",
    "raycast_views",
    "render_mesh",
    "SceneRenderer",
    "scene_frames",
]


def pattern_colors(points: np.ndarray, period: float = 0.05) -> np.ndarray:
    """A smooth, non-constant colour field: (M, 3) points → (M, 3) float32 in [0.1, 0.9]."""
    p = np.asarray(points, dtype=np.float64)
    check_shape(p, ("M", 3), "points")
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
    check_shape(v, ("V", 3), "vertices")
    if len(check_shape(f, ("F", 3), "faces")) == 0:
        raise ValueError("need faces (F > 0, 3), got none")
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
    """Exact one-sided views of a mesh from given cameras (:class:`OneSidedCaster`).

    Args: vertices (V, 3); faces (F, 3) (counter-clockwise = front); colors (V, 3) float in
    [0, 1]; K (3, 3) for every view (the image size is ``2 · (cx, cy) + 1``); poses (N, 4, 4)
    ``T_world_cam``. Returns a :class:`ViewSet`.
    """
    v = np.asarray(vertices, dtype=np.float64)
    col = check_shape(np.asarray(colors, dtype=np.float32), (len(v), 3), "colors")
    check_shape(K, (3, 3), "K")
    check_shape(poses, ("N", 4, 4), "poses")
    W, H = int(round(2 * K[0, 2] + 1)), int(round(2 * K[1, 2] + 1))
    caster = OneSidedCaster(v, faces)
    tri_col = col[caster.faces]  # (F, 3, 3)
    n_views = len(poses)
    color = np.zeros((n_views, H, W, 3), np.float32)
    depth = np.zeros((n_views, H, W), np.float32)
    for i, T in enumerate(poses):
        o, d = camera_rays(K, T, W, H)
        t, prim, uv = caster.trace_world(o, d)
        hit = prim >= 0
        depth[i].reshape(-1)[hit] = t[hit]
        color[i].reshape(-1, 3)[hit] = _interpolate(tri_col[prim[hit]], uv[hit])
    return ViewSet(
        color=np.clip(color, 0, 1),
        depth=depth,
        mask=depth > 0,
        K=np.repeat(np.asarray(K, np.float64)[None], n_views, 0),
        T_world_cam=np.asarray(poses, np.float64),
        meta={"backend": "open3d-raycast"},
    )


class SceneRenderer:
    """Several meshes seen together, as mapping frames: per pixel the nearest front face
    (:class:`OneSidedCaster` over all of them, built once), its colour, z-depth and instance
    id k + 1 for mesh k (0: nothing).

    Args: meshes: objects with ``vertices`` (V, 3) and ``faces`` (F, 3) (trimesh meshes, say);
    colors: one (V, 3) array in [0, 1] per mesh (default :func:`pattern_colors` of its
    vertices).
    """

    def __init__(self, meshes, colors=None):
        verts = [np.asarray(m.vertices, np.float64) for m in meshes]
        cols = colors or [pattern_colors(v) for v in verts]
        base = np.cumsum([0] + [len(v) for v in verts])
        faces = np.concatenate([np.asarray(m.faces, np.int64) + b for m, b in zip(meshes, base)])
        self.owner = np.concatenate([np.full(len(m.faces), k + 1) for k, m in enumerate(meshes)])
        self.caster = OneSidedCaster(np.concatenate(verts), faces)
        self.tri_col = np.concatenate([np.asarray(c, np.float32) for c in cols])[self.caster.faces]

    def frame(self, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int) -> Frame:
        """The frame seen by camera K (3, 3), T_world_cam (4, 4), width × height pixels."""
        T = np.asarray(check_shape(T_world_cam, (4, 4), "T_world_cam"), np.float64)
        o, d = camera_rays(K, T, width, height)
        t, prim, uv = self.caster.trace_world(o, d)
        hit = prim >= 0
        color = np.zeros((len(t), 3), np.float32)
        color[hit] = _interpolate(self.tri_col[prim[hit]], uv[hit])
        depth = np.where(hit, t, 0.0).astype(np.float32)
        inst = np.where(hit, self.owner[np.maximum(prim, 0)], 0)
        return Frame(
            color.reshape(height, width, 3),
            depth.reshape(height, width),
            inst.reshape(height, width),
            np.asarray(K, np.float64),
            T,
        )


def scene_frames(
    meshes, K: np.ndarray, poses: np.ndarray, width: int, height: int, colors=None
) -> list[Frame]:
    """:meth:`SceneRenderer.frame` for each of poses (N, 4, 4) ``T_world_cam``."""
    check_shape(poses, ("N", 4, 4), "poses")
    scene = SceneRenderer(meshes, colors)
    return [scene.frame(K, T, width, height) for T in np.asarray(poses, np.float64)]


def _interpolate(tri_values: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Barycentric interpolation: tri_values (M, 3, C) at vertices (0, 1, 2), uv (M, 2) →
    ``(1 − u − v)·a0 + u·a1 + v·a2`` (M, C)."""
    u, v = uv[:, 0:1], uv[:, 1:2]
    return (1 - u - v) * tri_values[:, 0] + u * tri_values[:, 1] + v * tri_values[:, 2]
