"""Meshes for tests, benchmarks and demos: an analytic open hemisphere and real sample meshes.

The real meshes are the scans that ship with pymeshlab (``pymeshlab/tests/sample_meshes``):
``colored_airplane.ply`` (vertex colours), ``bunny10k_textured.obj`` (texture, baked to vertex
colours), ``bunny.obj`` (no colours). :func:`open_cut` makes an open surface out of any of them,
the way Replica objects are open pieces of one closed surface.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from pipeline.render.mesh import RenderMesh, load_mesh, mesh_from_arrays


def sample_mesh_dir() -> Path:
    """Folder of pymeshlab's sample meshes (found without importing pymeshlab)."""
    spec = importlib.util.find_spec("pymeshlab")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("pymeshlab is not installed: its sample meshes are needed")
    return Path(list(spec.submodule_search_locations)[0]) / "tests" / "sample_meshes"


def sample_mesh(name: str) -> RenderMesh:
    """A pymeshlab sample mesh by file name, e.g. ``"colored_airplane.ply"``."""
    return load_mesh(sample_mesh_dir() / name)


def hemisphere(
    radius: float = 0.5,
    n_theta: int = 48,
    n_phi: int = 96,
    inward: bool = True,
    center=(0.0, 0.0, 0.0),
) -> RenderMesh:
    """The lower half (z <= 0) of a sphere, open at z = 0, normals inward (default) or outward.

    Rings at polar angles θ_i = π/2 + (π/2)·i/n_theta (i < n_theta), one pole vertex; colours
    vary with position (r, g, b) = (0.5 + 0.5x/ρ, 0.5 + 0.5y/ρ, 0.2 − 0.6z/ρ).
    """
    th = np.pi / 2 + (np.pi / 2) * np.arange(n_theta) / n_theta  # (T,)
    ph = 2 * np.pi * np.arange(n_phi) / n_phi  # (P,)
    st, ct = np.sin(th)[:, None], np.cos(th)[:, None]
    ring = np.stack([st * np.cos(ph), st * np.sin(ph), np.broadcast_to(ct, (n_theta, n_phi))])
    v = np.concatenate([ring.reshape(3, -1).T, [[0.0, 0.0, -1.0]]])  # unit sphere points
    idx = np.arange(n_theta * n_phi).reshape(n_theta, n_phi)
    a, b = idx[:-1], idx[1:]
    a1, b1 = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    # outward-facing (counter-clockwise seen from outside) for a lower-half sphere
    quads = [np.stack([a, a1, b], -1), np.stack([a1, b1, b], -1)]
    pole = len(v) - 1
    last, last1 = idx[-1], np.roll(idx[-1], -1)
    fan = np.stack([last, last1, np.full_like(last, pole)], -1)
    f = np.concatenate([q.reshape(-1, 3) for q in quads] + [fan])
    tri = v[f]
    outward = np.einsum(
        "ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), tri.mean(1)
    )
    f = np.where((outward > 0)[:, None] == inward, f[:, ::-1], f)
    colors = np.stack([0.5 + 0.5 * v[:, 0], 0.5 + 0.5 * v[:, 1], 0.2 - 0.6 * v[:, 2]], 1)
    normals = -v if inward else v
    return mesh_from_arrays(v * radius + np.asarray(center), f, np.clip(colors, 0, 1), normals)


def open_cut(mesh: RenderMesh, axis: int = 2, quantile: float = 0.6) -> RenderMesh:
    """Keep the faces whose centroid lies below a quantile along ``axis``: an open surface."""
    cent = mesh.vertices[mesh.faces].mean(axis=1)[:, axis]
    keep = cent <= np.quantile(cent, quantile)
    used, inv = np.unique(mesh.faces[keep], return_inverse=True)
    return RenderMesh(
        mesh.vertices[used], inv.reshape(-1, 3), mesh.colors[used], mesh.normals[used]
    )


def subdivided(mesh: RenderMesh, times: int = 1) -> RenderMesh:
    """Midpoint subdivision (each face into 4), colours and normals interpolated."""
    import trimesh

    v, f = mesh.vertices, mesh.faces
    attrs = np.concatenate([mesh.colors, mesh.normals], axis=1).astype(np.float64)
    for _ in range(times):
        v2, f2, extra = trimesh.remesh.subdivide(v, f, vertex_attributes={"a": attrs})
        v, f, attrs = v2, f2, extra["a"]
    return mesh_from_arrays(v, f, attrs[:, :3], attrs[:, 3:])


def benchmark_mesh(target_faces: int = 100_000) -> RenderMesh:
    """The textured bunny (colours baked) subdivided to at least ``target_faces`` faces, then
    trimmed to ``target_faces`` by dropping the faces of its highest part (an open surface)."""
    m = sample_mesh("bunny10k_textured.obj")
    while len(m.faces) < target_faces:
        m = subdivided(m, 1)
    return open_cut(m, axis=1, quantile=target_faces / len(m.faces))
