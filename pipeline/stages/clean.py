"""Clean stage: per object, remove stray pieces and bad faces, drop non-objects, orient faces.

Steps (thresholds in :class:`CleanConfig`, paper §3.3 and Fig. 9):

1. **tiny** — fewer than ``min_vertices`` (50) vertices: dropped.
2. **bad faces** — pymeshlab: duplicate vertices merged, duplicate and zero-area faces removed,
   unreferenced vertices removed.
3. **outliers** — the mesh is split into connected components; starting from the largest (by
   area) a component is kept when its nearest vertex lies within ``outlier_distance`` of what
   is kept already (scipy KD-tree), repeated until nothing changes. Stray pieces far from the
   main body go.
4. **flat** — PCA extents e₁ ≥ e₂ ≥ e₃ of the kept vertices: ``e₃ < flat_thickness`` and
   ``e₁ < flat_max_size`` marks a small flat thing (a product tag): dropped.
5. **one side of open surfaces** — face winding is made consistent within each component
   (trimesh ``fix_winding``); a component whose area-weighted agreement with the original face
   normals is negative is flipped back, so the source's outward orientation is kept. Vertex
   normals (area-weighted) are written with the mesh: the render stage culls faces whose
   normal faces away from the camera.

Everything runs in float64. An object farther than :data:`RECENTRE_BEYOND` (1 km) from the
origin (geo-referenced meshes: UTM coordinates) is then stored recentred on its box centre c,
with ``T_world_canonical`` = translation by c (exact, float64) in ``meta.json``: the mesh file,
the renders and the fit are float32 and would quantize such coordinates to 0.5 m steps. The
library keeps that transform (``online.Library.info(id).T_world_canonical``) and its world box.

Output: ``mesh.ply`` (binary, triangles, vertex colours uchar, vertex normals; canonical frame)
and ``meta.json`` (box in the same frame, counts, what was removed, ``T_world_canonical`` when
recentred).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from online.atomic import write_bytes, write_text
from pipeline.engine.stage import Dropped, Stage, StageContext
from pipeline.sources.ingest import load_raw


@dataclass
class CleanConfig:
    """Thresholds of the clean stage."""

    min_vertices: int = 50
    """Objects with fewer vertices are dropped as tiny (paper §3.3)."""
    outlier_distance: float = 0.05
    """A connected piece farther than this (metres) from the object's body is an outlier."""
    flat_thickness: float = 0.005
    """An object thinner than this (metres, smallest PCA extent) ... """
    flat_max_size: float = 0.25
    """... and smaller than this (metres, largest extent) is a flat tag: dropped."""
    min_face_area: float = 1e-12
    """Faces of smaller area (m²) are degenerate and removed."""


def _pymeshlab_clean(v, f, c, min_area):
    """Duplicate vertices/faces, null faces, unreferenced vertices, via pymeshlab."""
    import pymeshlab

    rgba = np.concatenate([c / 255.0, np.ones((len(c), 1))], 1)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32), v_color_matrix=rgba)
    )
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    v2, f2 = m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)
    c2 = np.clip(np.round(m.vertex_color_matrix()[:, :3] * 255), 0, 255).astype(np.uint8)
    if len(f2):  # pymeshlab's null-face test is exact zero; also drop slivers below min_area
        area = 0.5 * np.linalg.norm(
            np.cross(v2[f2[:, 1]] - v2[f2[:, 0]], v2[f2[:, 2]] - v2[f2[:, 0]]), axis=1
        )
        f2 = f2[area > min_area]
    return v2, f2, c2


def _components(mesh) -> np.ndarray:
    import trimesh

    return trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))


def remove_outliers(mesh, distance: float):
    """Keep the largest component and every component within ``distance`` of what is kept.

    Returns (face mask (F,) bool, number of components removed).
    """
    from scipy.spatial import cKDTree

    labels = _components(mesh)
    n = labels.max() + 1
    area = np.bincount(labels, weights=mesh.area_faces, minlength=n)
    verts_of = [np.unique(mesh.faces[labels == k]) for k in range(n)]
    kept = {int(np.argmax(area))}
    changed = True
    while changed:
        changed = False
        tree = cKDTree(mesh.vertices[np.concatenate([verts_of[k] for k in kept])])
        for k in range(n):
            if k in kept:
                continue
            d, _ = tree.query(mesh.vertices[verts_of[k]], k=1, distance_upper_bound=distance)
            if np.isfinite(d).any():
                kept.add(k)
                changed = True
    return np.isin(labels, list(kept)), n - len(kept)


def pca_extents(points: np.ndarray) -> np.ndarray:
    """Extents of ``points`` (N, 3) along its principal axes, largest first. Returns (3,)."""
    x = points - points.mean(0)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    proj = x @ vt.T
    return np.sort(proj.max(0) - proj.min(0))[::-1]


def orient_one_side(mesh) -> int:
    """Consistent winding per component, keeping the source's orientation. Returns #flipped comps."""
    import trimesh

    before = mesh.face_normals.copy()
    trimesh.repair.fix_winding(mesh)
    after = mesh.face_normals
    labels = _components(mesh)
    agree = np.einsum("ij,ij->i", before, after) * mesh.area_faces
    score = np.bincount(labels, weights=agree, minlength=labels.max() + 1)
    flip = np.isin(labels, np.nonzero(score < 0)[0])
    if flip.any():
        faces = mesh.faces.copy()
        faces[flip] = faces[flip][:, ::-1]
        mesh.faces = faces
    return int((score < 0).sum())


def clean_arrays(v: np.ndarray, f: np.ndarray, c: np.ndarray, cfg: CleanConfig):
    """Clean one object's arrays. Returns (trimesh.Trimesh, report dict); raises Dropped."""
    import trimesh

    if len(v) < cfg.min_vertices:
        raise Dropped(f"tiny: {len(v)} vertices < {cfg.min_vertices}", {"n_vertices": len(v)})
    v2, f2, c2 = _pymeshlab_clean(np.asarray(v, np.float64), f, c, cfg.min_face_area)
    rep = {"faces_in": int(len(f)), "bad_faces_removed": int(len(f) - len(f2))}
    if len(f2) == 0:
        raise Dropped("empty: no valid faces left after removing degenerate ones")
    mesh = trimesh.Trimesh(v2, f2, vertex_colors=c2, process=False)
    keep, n_out = remove_outliers(mesh, cfg.outlier_distance)
    rep["outlier_faces_removed"], rep["outlier_pieces_removed"] = int((~keep).sum()), int(n_out)
    mesh.update_faces(keep)
    mesh.remove_unreferenced_vertices()
    if len(mesh.vertices) < cfg.min_vertices:
        raise Dropped(f"tiny: {len(mesh.vertices)} vertices < {cfg.min_vertices} after cleaning")
    ext = pca_extents(mesh.vertices)
    rep["pca_extents"] = ext.round(5).tolist()
    if ext[2] < cfg.flat_thickness and ext[0] < cfg.flat_max_size:
        raise Dropped(
            f"flat: {ext[2] * 1000:.1f} mm thick < {cfg.flat_thickness * 1000:.1f} mm and "
            f"{ext[0] * 100:.1f} cm < {cfg.flat_max_size * 100:.1f} cm",
            {"pca_extents": rep["pca_extents"]},
        )
    rep["components_flipped"] = orient_one_side(mesh)
    return mesh, rep


class CleanStage(Stage):
    """Per object: ingest's raw mesh → cleaned, one-side-oriented ``mesh.ply``."""

    name = "clean"
    version = 1
    config_cls = CleanConfig
    upstream = ("ingest",)
    main_output = "mesh.ply"

    def run(self, ctx: StageContext) -> dict:

        raw = load_raw(ctx.inputs["ingest"])
        mesh, rep = clean_arrays(raw["vertices"], raw["faces"], raw["colors"], ctx.config)
        T = recentre(mesh)
        write_clean_mesh(ctx.out_dir / "mesh.ply", mesh)
        lo, hi = mesh.bounds
        meta = {
            "id": ctx.obj.id,
            "class_name": ctx.obj.class_name,
            "box_min": lo.tolist(),
            "box_max": hi.tolist(),
            "n_vertices": len(mesh.vertices),
            "n_faces": len(mesh.faces),
            **rep,
        }
        if T is not None:
            meta["T_world_canonical"] = T.tolist()
        write_text(ctx.out_dir / "meta.json", json.dumps(meta, indent=1))
        return meta


RECENTRE_BEYOND = 1000.0
"""Objects whose box centre lies farther than this (metres, any axis) from the origin are
stored recentred: float32 (the mesh file, the renderer, the fit) resolves 6e-5 m at 1 km but
0.5 m at 5e6 m."""


def recentre(mesh) -> np.ndarray | None:
    """Move a far object (:data:`RECENTRE_BEYOND`) to its box centre c, in place, in float64:
    canonical = world − c. Returns ``T_world_canonical`` (4, 4) = translation by c (c is
    stored exactly: JSON round-trips float64), or None for an object left in world
    coordinates (identity)."""
    lo, hi = np.asarray(mesh.bounds, np.float64)
    c = (lo + hi) / 2.0
    if np.abs(c).max() <= RECENTRE_BEYOND:
        return None
    mesh.vertices = np.asarray(mesh.vertices, np.float64) - c
    T = np.eye(4)
    T[:3, 3] = c
    return T


def write_clean_mesh(path: Path, mesh) -> None:
    """Binary PLY with vertex colours (uchar) and area-weighted vertex normals."""

    mesh.vertex_normals  # noqa: B018 - computed (and cached) from the oriented faces
    write_bytes(path, mesh.export(file_type="ply", encoding="binary", vertex_normal=True))
