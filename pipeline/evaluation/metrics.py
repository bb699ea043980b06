"""Mesh reconstruction metrics (vMAP's protocol), used by the fit stage and the online evaluation.

From N points sampled uniformly on each surface (P on the reconstruction, G on the ground
truth) and scipy KD-trees:

    accuracy     = mean_{p ∈ P} min_{g ∈ G} ‖p − g‖        (cm)
    completion   = mean_{g ∈ G} min_{p ∈ P} ‖g − p‖        (cm)
    CR@τ         = |{g ∈ G : min_p ‖g − p‖ < τ}| / |G|     (τ = 1 cm, 5 cm; in %)

vMAP (``metric/eval_3D_obj.py``) crops the reconstruction to the ground truth's **oriented**
box (``trimesh.bounds.oriented_bounds``) with its extents divided by 0.9, cutting faces along
the box's six planes (:func:`crop_to_oriented_box`: a face across a plane keeps its inside
part); :func:`crop_to_box` is the older axis-aligned, whole-face crop. No culling here
(:mod:`pipeline.evaluation.objects` culls unseen parts).
"""

from __future__ import annotations

import numpy as np

from online.o3dlog import logged
from online.shapes import check_shape

__all__ = [
    "sample_points",
    "point_metrics",
    "mesh_metrics",
    "crop_to_box",
    "oriented_box",
    "crop_to_oriented_box",
    "surface_metrics",
]


def sample_points(mesh, n: int = 10000, seed: int = 0) -> np.ndarray:
    """``n`` points uniformly on a trimesh surface (area-weighted), seeded. Returns (n, 3)."""
    import trimesh

    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise ValueError("cannot sample points on an empty mesh")
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def point_metrics(
    pred: np.ndarray, gt: np.ndarray, thresholds: tuple[float, ...] = (0.01, 0.05)
) -> dict[str, float]:
    """Metrics between point sets pred (P, 3) and gt (G, 3), in metres.

    Returns: accuracy_cm, completion_cm, and cr_<τ in cm>cm (percent) per threshold,
    e.g. ``cr_1cm``, ``cr_5cm``; an empty ``pred`` gives inf / 0.
    """
    from scipy.spatial import cKDTree

    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.size == 0:
        pred = pred.reshape(0, 3)
    check_shape(pred, ("P", 3), "pred")
    check_shape(gt, ("G", 3), "gt")
    if len(gt) == 0:
        raise ValueError("ground-truth point set is empty")
    out: dict[str, float] = {}
    if len(pred) == 0:
        out["accuracy_cm"] = out["completion_cm"] = float("inf")
        for t in thresholds:
            out[f"cr_{t * 100:g}cm"] = 0.0
        return out
    d_acc, _ = cKDTree(gt).query(pred)
    d_comp, _ = cKDTree(pred).query(gt)
    out["accuracy_cm"] = float(d_acc.mean() * 100)
    out["completion_cm"] = float(d_comp.mean() * 100)
    for t in thresholds:
        out[f"cr_{t * 100:g}cm"] = float((d_comp < t).mean() * 100)
    return out


def crop_to_box(mesh, box_min: np.ndarray, box_max: np.ndarray, enlarge: float = 1 / 0.9):
    """Faces of ``mesh`` whose vertices all lie in the box (box_min, box_max (3,)) scaled by
    ``enlarge`` about its centre."""
    lo, hi = np.asarray(box_min, np.float64), np.asarray(box_max, np.float64)
    check_shape(lo, (3,), "box_min")
    check_shape(hi, (3,), "box_max")
    c = (lo + hi) / 2
    h = (hi - lo) / 2 * enlarge
    inside = np.all(np.abs(mesh.vertices - c) <= h, axis=1)
    keep = inside[mesh.faces].all(axis=1)
    out = mesh.submesh([np.flatnonzero(keep)], append=True) if keep.any() else mesh.copy()
    if not keep.any():
        out.update_faces(np.zeros(len(mesh.faces), bool))
    return out


@logged
def surface_metrics(pred, gt, thresholds: tuple[float, ...] = (0.01, 0.05)) -> dict[str, float]:
    """The metrics of :func:`point_metrics` on the full meshes instead of samples: accuracy
    over every vertex of ``pred`` (its exact distance to ``gt``'s triangles), completion and
    CR over every vertex of ``gt`` (to ``pred``'s triangles), Open3D ``RaycastingScene``
    point–triangle distances. No sampling floor: a reconstruction equal to the ground truth
    scores 0 cm and 100 %. An empty ``pred`` gives inf / 0."""
    import open3d as o3d

    def dist(points: np.ndarray, mesh) -> np.ndarray:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32)
        )
        return scene.compute_distance(np.asarray(points, np.float32)).numpy().astype(np.float64)

    if len(gt.faces) == 0:
        raise ValueError("ground-truth mesh is empty")
    out: dict[str, float] = {}
    if len(pred.faces) == 0:
        out["accuracy_cm"] = out["completion_cm"] = float("inf")
        out.update({f"cr_{t * 100:g}cm": 0.0 for t in thresholds})
        return out
    pv = np.asarray(pred.vertices)[np.unique(pred.faces)]
    gv = np.asarray(gt.vertices)[np.unique(gt.faces)]
    d_acc, d_comp = dist(pv, gt), dist(gv, pred)
    out["accuracy_cm"] = float(d_acc.mean() * 100)
    out["completion_cm"] = float(d_comp.mean() * 100)
    for t in thresholds:
        out[f"cr_{t * 100:g}cm"] = float((d_comp < t).mean() * 100)
    return out


def oriented_box(mesh) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-volume oriented box of a mesh (``trimesh.bounds.oriented_bounds``):
    ``(T_world_box (4, 4), extents (3,))``, the box centred at the origin of its frame."""
    import trimesh

    T_box_world, extents = trimesh.bounds.oriented_bounds(mesh)
    return np.linalg.inv(T_box_world), np.asarray(extents, np.float64)


def clip_to_halfspace(
    vertices: np.ndarray,
    faces: np.ndarray,
    attrs: np.ndarray | None,
    origin: np.ndarray,
    normal: np.ndarray,
):
    """Triangles (F, 3) of vertices (V, 3) cut to the half-space (x − origin) · normal ≥ 0.

    With d_i the signed distance of vertex i: a face with 3 vertices inside stays, with 0 goes;
    one crossing the plane is cut at the edge points p = a + (b − a) · d_a / (d_a − d_b) — one
    inside vertex a gives the triangle (a, p_ab, p_ac), two (a, b) give (a, b, p_bc) and
    (a, p_bc, p_ca) — winding kept. ``attrs`` (V, C) (e.g. colours) are interpolated the same
    way. Returns (vertices, faces, attrs) (new vertices appended, unused ones kept).
    """
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    A = None if attrs is None else np.asarray(attrs, np.float64)
    d = (V - np.asarray(origin, np.float64)) @ np.asarray(normal, np.float64)
    ins = d[F] >= 0  # (F, 3)
    k = ins.sum(1)
    out_f = [F[k == 3]]
    new_v, new_a = [V], [A] if A is not None else None
    n0 = len(V)

    def cut(i, j):  # edge points between vertex arrays i, j (M,): (M, 3), attrs
        t = (d[i] / (d[i] - d[j]))[:, None]
        return V[i] + (V[j] - V[i]) * t, (None if A is None else A[i] + (A[j] - A[i]) * t)

    for n_in in (1, 2):
        sel = F[k == n_in]
        if not len(sel):
            continue
        # rotate each face (cyclically) so that the lone vertex (inside for 1, outside for 2) is
        # first for 1 and last for 2
        lone = ins[k == n_in] if n_in == 1 else ~ins[k == n_in]
        r = np.argmax(lone, 1) + (0 if n_in == 1 else 1)  # shift so lone lands at 0 or 2
        idx = (np.arange(3)[None, :] + r[:, None]) % 3
        a, b, c = (np.take_along_axis(sel, idx, 1)[:, j] for j in range(3))
        m = len(a)
        if n_in == 1:
            pab, aab = cut(a, b)
            pac, aac = cut(a, c)
            base = n0 + sum(len(x) for x in new_v[1:])
            new_v += [pab, pac]
            if A is not None:
                new_a += [aab, aac]
            e = np.arange(m)
            out_f.append(np.column_stack([a, base + e, base + m + e]))
        else:
            pbc, abc = cut(b, c)
            pca, aca = cut(a, c)
            base = n0 + sum(len(x) for x in new_v[1:])
            new_v += [pbc, pca]
            if A is not None:
                new_a += [abc, aca]
            e = np.arange(m)
            out_f += [
                np.column_stack([a, b, base + e]),
                np.column_stack([a, base + e, base + m + e]),
            ]
    Vn = np.concatenate(new_v)
    An = None if A is None else np.concatenate(new_a)
    return Vn, np.concatenate(out_f).astype(np.int64), An


def crop_to_oriented_box(mesh, gt, enlarge: float = 1 / 0.9):
    """``mesh`` cut to ``gt``'s oriented box with its extents scaled by ``enlarge`` (vMAP).

    In the box frame (:func:`oriented_box`) the kept region is |x_d| ≤ h_d = extent_d ·
    enlarge / 2; each of the six planes x_d = ±h_d cuts the faces that cross it
    (:func:`clip_to_halfspace`: what vMAP's ``Trimesh.slice_plane`` does, no cap). Vertex
    colours are interpolated. Returns a new mesh, empty when nothing is inside.
    """
    import trimesh

    T, ext = oriented_box(gt)
    h = ext * enlarge / 2
    R, t = T[:3, :3], T[:3, 3]
    axes = np.concatenate([np.eye(3), -np.eye(3)])  # (6, 3) outward normals, box frame
    origins = (axes * np.concatenate([h, h])[:, None]) @ R.T + t  # (6, 3) world
    normals = -axes @ R.T  # (6, 3) pointing inside
    V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    cols = None
    if mesh.visual.kind == "vertex":
        cols = np.asarray(mesh.visual.vertex_colors, np.float64)
    for o, n in zip(origins, normals):
        if not len(F):
            break
        V, F, cols = clip_to_halfspace(V, F, cols, o, n)
    if not len(F):
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    out = trimesh.Trimesh(V, F, process=False)
    if cols is not None:
        out.visual.vertex_colors = np.clip(np.round(cols), 0, 255).astype(np.uint8)
    out.remove_unreferenced_vertices()
    return out


def mesh_metrics(
    pred,
    gt,
    n_points: int = 10000,
    seed: int = 0,
    thresholds: tuple[float, ...] = (0.01, 0.05),
    crop: bool = False,
) -> dict[str, float]:
    """vMAP metrics between two trimesh meshes (see the module docstring).

    Args: crop: crop ``pred`` to ``gt``'s oriented box enlarged by 1/0.9 first (vMAP's).
    """
    if crop:
        pred = crop_to_oriented_box(pred, gt)
    gt_pts = sample_points(gt, n_points, seed)
    pred_pts = sample_points(pred, n_points, seed + 1) if len(pred.faces) else np.zeros((0, 3))
    return point_metrics(pred_pts, gt_pts, thresholds)
