"""The mesh every backend renders: triangles, per-vertex colours and normals, checked once.

Conventions: counter-clockwise winding seen from outside, so the face normal
``n_f = (v1 - v0) × (v2 - v0)`` points out of the surface; a ray with direction ``d`` hits a
face from its *front* when ``n_f · d < 0`` and from its *back* otherwise. Colours are the stored
vertex colours divided by 255, used as they are (no sRGB conversion) by every backend.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from online.errors import InputError
from online.shapes import check_shape, shape_matches

DEFAULT_ALBEDO = 0.7
"""Grey used for meshes without vertex colours."""


@dataclass
class RenderMesh:
    """A triangle mesh ready to render."""

    vertices: np.ndarray
    """(V, 3) float64 positions (world frame)."""
    faces: np.ndarray
    """(F, 3) int64 vertex indices, counter-clockwise seen from the front."""
    colors: np.ndarray
    """(V, 3) float32 albedo in [0, 1]."""
    normals: np.ndarray
    """(V, 3) float32 unit vertex normals (for shading only; culling uses the winding)."""

    def __post_init__(self) -> None:
        V = len(check_shape(self.vertices, ("V", 3), "vertices"))
        check_shape(self.faces, ("F", 3), "faces")
        check_shape(self.colors, (V, 3), "colors")
        check_shape(self.normals, (V, 3), "normals")

    @property
    def center(self) -> np.ndarray:
        """(3,) centre of the axis-aligned bounding box."""
        return 0.5 * (self.vertices.min(axis=0) + self.vertices.max(axis=0))

    @property
    def radius(self) -> float:
        """Radius of the bounding sphere about :attr:`center`."""
        return float(np.linalg.norm(self.vertices - self.center, axis=1).max())

    def face_normals(self) -> np.ndarray:
        """(F, 3) float64 unnormalised ``(v1 - v0) × (v2 - v0)``."""
        v = self.vertices[self.faces]
        return np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])

    def translated(self, offset: np.ndarray) -> RenderMesh:
        """The same mesh moved by ``offset`` (3,)."""
        return RenderMesh(self.vertices + np.asarray(offset), self.faces, self.colors, self.normals)


def _vertex_colors(mesh, path: Path) -> np.ndarray:
    visual = mesh.visual
    kind = getattr(visual, "kind", None)
    if kind is None:
        return np.full((len(mesh.vertices), 3), DEFAULT_ALBEDO, np.float32)
    if kind == "texture":  # bake the texture to vertex colours (clean meshes carry vertex colours)
        visual = visual.to_color()
    rgba = np.asarray(visual.vertex_colors)
    if not shape_matches(rgba.shape, (len(mesh.vertices), 4)):
        raise InputError(path, f"vertex colours have shape {rgba.shape}, expected one per vertex")
    return rgba[:, :3].astype(np.float32) / 255.0


def mesh_from_arrays(
    vertices, faces, colors=None, normals=None, path: str | Path | None = None
) -> RenderMesh:
    """Check and assemble a :class:`RenderMesh`; bad data raises :class:`InputError` naming ``path``.

    Missing colours become grey (:data:`DEFAULT_ALBEDO`); missing normals are area-weighted
    face normals averaged at each vertex.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if not shape_matches(v.shape, ("V", 3)) or len(v) == 0:
        raise InputError(path, f"mesh has no vertices (vertex array shape {v.shape})")
    if f.size == 0:
        raise InputError(path, "mesh has no faces")
    if not shape_matches(f.shape, ("F", 3)):
        raise InputError(path, f"faces must be triangles, got face array of shape {f.shape}")
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v).all(axis=1)).sum())
        raise InputError(path, f"{bad} vertices have NaN or infinite coordinates")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(path, f"face indices out of range [0, {len(v)}): {f.min()}..{f.max()}")
    if colors is None:
        c = np.full((len(v), 3), DEFAULT_ALBEDO, np.float32)
    else:
        c = np.asarray(colors, dtype=np.float32)
        if not shape_matches(c.shape, (len(v), 3)) or not np.isfinite(c).all():
            raise InputError(path, f"vertex colours must be finite and (V, 3), got {c.shape}")
        c = np.clip(c, 0.0, 1.0)
    n = _unit_normals(v, f, normals)
    return RenderMesh(v, f, c, n)


def _unit_normals(v: np.ndarray, f: np.ndarray, normals) -> np.ndarray:
    if normals is not None:
        n = check_shape(np.asarray(normals, dtype=np.float64), v.shape, "normals")
    else:
        tri = v[f]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n = np.zeros_like(v)
        for k in range(3):
            np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 1e-20, n / np.maximum(length, 1e-20), 0.0)
    return np.nan_to_num(n).astype(np.float32)


def load_mesh(path: str | Path) -> RenderMesh:
    """Load a triangle mesh file (the clean stage's ``mesh.ply``) with ``trimesh``, no processing.

    Raises :class:`InputError` for a missing or unreadable file, a mesh without faces, NaN or
    infinite vertices, or face indices out of range.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "mesh file not found")
    try:
        mesh = trimesh.load(path, process=False)  # (force="mesh" would drop stored normals)
        if isinstance(mesh, trimesh.Scene) and len(mesh.geometry) == 1:
            mesh = next(iter(mesh.geometry.values()))
        elif isinstance(mesh, trimesh.Scene) and len(mesh.geometry) > 1:
            mesh = mesh.to_mesh()
    except Exception as exc:  # trimesh raises many types on corrupt files
        raise InputError(path, f"cannot read mesh ({type(exc).__name__}: {exc})") from exc
    if isinstance(mesh, trimesh.PointCloud):
        raise InputError(path, f"mesh has no faces (a point cloud of {len(mesh.vertices)} points)")
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(path, f"not a triangle mesh (loaded {type(mesh).__name__})")
    faces = np.asarray(mesh.faces)
    if faces.size == 0:
        raise InputError(path, "mesh has no faces")
    verts = np.asarray(mesh.vertices)
    if not np.isfinite(verts).all():  # check before trimesh computes normals from them
        bad = int((~np.isfinite(verts).all(axis=1)).sum())
        raise InputError(path, f"{bad} vertices have NaN or infinite coordinates")
    colors = _vertex_colors(mesh, path)
    normals = None
    if "vertex_normals" in mesh._cache.cache:  # normals stored in the file
        normals = np.asarray(mesh.vertex_normals)
    return mesh_from_arrays(verts, faces, colors, normals, path=path)
