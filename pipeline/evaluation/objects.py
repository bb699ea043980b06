"""Object-level evaluation of reconstructed meshes against ground truth (paper §3.4, vMAP).

Per object, points are sampled on the reconstruction P and the ground truth G
(:mod:`pipeline.evaluation.metrics`: accuracy, completion, CR@1 cm / 5 cm), and the scene's figure is the
mean over the evaluated objects. Three protocols, chosen by :class:`EvalConfig` and the caller:

* **whole**: the full ground-truth object (parts the sequence never saw included);
* **seen**: both meshes culled to what the input frames saw first (:func:`seen_vertices`,
  ESLAM's culling with the paper's τ = 2 cm for objects);
* **vmap**: vMAP's protocol: every object (no cleaning, the caller's choice), 10k points,
  the reconstruction cut to the ground truth's oriented box enlarged by 1/0.9
  (:func:`pipeline.evaluation.metrics.crop_to_oriented_box`, as vMAP's ``eval_3D_obj.py``), no culling.

``n_points = 0`` scores the full meshes (:func:`pipeline.evaluation.metrics.surface_metrics`: every vertex,
exact point–triangle distances) instead of samples.

Culling (ESLAM): a vertex p is seen in a frame (depth D, K, ``T_world_cam``) when, with
p_c = T_world_cam⁻¹ p and (u, v) = (fx x/z + cx, fy y/z + cy),

    z > 0,   0 ≤ u ≤ W − 1,   0 ≤ v ≤ H − 1,   D(u, v) > 0   and   z ≤ D(u, v) + τ,

D bilinearly interpolated between the four pixel centres around (u, v) when all four hold a
depth, else the nearest pixel's depth (0 = no depth: not seen). Vertices seen in at least one
frame are kept; a face goes only when all three of its vertices are unseen.

Objects are matched by instance id, or (``--match geometry``, for maps whose ids are tracks of
a segmenter's masks: ``priorlib-map --associate``) by :func:`match_by_geometry`. A ground-truth object with no reconstruction is listed as
``missing`` (not in the means); under **seen**, one that no frame saw is ``unseen``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from online.camera import project
from online.shapes import check_shape
from pipeline.evaluation.metrics import (
    crop_to_oriented_box,
    point_metrics,
    sample_points,
    surface_metrics,
)

__all__ = [
    "EvalConfig",
    "sample_depth",
    "seen_in_frame",
    "seen_vertices",
    "cull_unseen",
    "evaluate_objects",
    "error_colors",
    "vertex_errors",
]


@dataclass
class EvalConfig:
    """How reconstructed objects are scored."""

    n_points: int = 10000
    """Points sampled on each mesh (vMAP: 10,000); 0: the full meshes (every vertex)."""
    thresholds: tuple[float, ...] = (0.01, 0.05)
    """Completion-ratio distances in metres (1 cm, 5 cm)."""
    crop: bool = False
    """Cut the reconstruction to the ground truth's oriented box enlarged by 1/0.9 first
    (vMAP does)."""
    tau: float = 0.02
    """Culling tolerance in metres for the seen protocol (paper: 2 cm for objects)."""
    seed: int = 0
    """Seed of the point sampling."""


def sample_depth(depth: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Depth at sub-pixel positions (u, v) inside the image (pixel centres at integers).

    Bilinear over the four surrounding pixel centres when all four hold a depth (> 0), the
    nearest pixel's depth otherwise. Args: depth (H, W); u, v (N,) with 0 ≤ u ≤ W − 1 and
    0 ≤ v ≤ H − 1. Returns (N,) float64 (0 where there is no depth).
    """
    depth = check_shape(np.asarray(depth), ("H", "W"), "depth")
    H, W = depth.shape
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    check_shape(u, ("N",), "u")
    check_shape(v, u.shape, "v")
    x0 = np.clip(np.floor(u).astype(np.int64), 0, W - 1)
    y0 = np.clip(np.floor(v).astype(np.int64), 0, H - 1)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    a, b = u - x0, v - y0
    d00, d01, d10, d11 = depth[y0, x0], depth[y0, x1], depth[y1, x0], depth[y1, x1]
    bil = (1 - b) * ((1 - a) * d00 + a * d01) + b * ((1 - a) * d10 + a * d11)
    near = depth[
        np.clip(np.rint(v).astype(np.int64), 0, H - 1),
        np.clip(np.rint(u).astype(np.int64), 0, W - 1),
    ]
    full = (d00 > 0) & (d01 > 0) & (d10 > 0) & (d11 > 0)
    return np.where(full, bil, near).astype(np.float64)


def seen_in_frame(
    points: np.ndarray, depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, tau: float = 0.02
) -> np.ndarray:
    """Which world points (N, 3) one frame sees (module docstring's test). Returns (N,) bool."""
    depth = check_shape(np.asarray(depth), ("H", "W"), "depth")
    H, W = depth.shape
    uv, z = project(points, K, T_world_cam)
    with np.errstate(invalid="ignore"):
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1)
        inside &= (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    out = np.zeros(len(z), bool)
    idx = np.flatnonzero(inside)
    D = sample_depth(depth, uv[idx, 0], uv[idx, 1])
    out[idx] = (D > 0) & (z[idx] <= D + tau)
    return out


def seen_vertices(vertices: np.ndarray, frames: Iterable, tau: float = 0.02) -> np.ndarray:
    """Vertices (V, 3) seen in at least one frame; frames yield (depth, K, T_world_cam).

    Each frame only tests the vertices no earlier frame saw. Returns (V,) bool.
    """
    V = np.asarray(vertices, np.float64)
    check_shape(V, ("V", 3), "vertices")
    seen = np.zeros(len(V), bool)
    for depth, K, T in frames:
        todo = np.flatnonzero(~seen)
        if len(todo) == 0:
            break
        seen[todo[seen_in_frame(V[todo], depth, K, T, tau)]] = True
    return seen


def cull_unseen(mesh, seen: np.ndarray):
    """A copy of ``mesh`` without the faces whose three vertices are all unseen (V,) bool."""
    seen = np.asarray(seen, bool)
    check_shape(seen, (len(mesh.vertices),), "seen")
    out = mesh.copy()
    out.update_faces(seen[mesh.faces].any(axis=1))
    out.remove_unreferenced_vertices()
    return out


def _cull_all(meshes: dict, frames: Iterable, tau: float) -> dict:
    """Cull every mesh of ``{key: mesh}`` with one pass over the frames."""
    keys = [k for k, m in meshes.items() if m is not None]
    counts = [len(meshes[k].vertices) for k in keys]
    if not keys:
        return dict(meshes)
    allv = np.concatenate([np.asarray(meshes[k].vertices) for k in keys])
    seen = np.split(seen_vertices(allv, frames, tau), np.cumsum(counts)[:-1])
    out = dict(meshes)
    for k, s in zip(keys, seen):
        out[k] = cull_unseen(meshes[k], s)
    return out


def evaluate_objects(
    pred: dict, gt: dict, cfg: EvalConfig | None = None, frames: Iterable | None = None
) -> dict:
    """Score reconstructions ``{id: trimesh}`` against ground truth ``{id: trimesh}``.

    With ``frames`` (an iterable of (depth, K, T_world_cam)) both sides are culled to what
    the frames saw (protocol **seen**). Returns ``{"objects": {id: metrics + face counts},
    "mean": metrics averaged over the objects, "n_objects", "missing", "unseen", "extra"}``;
    the culled meshes are under ``"meshes"`` (id → (pred, gt)) for heat maps.
    """
    cfg = cfg or EvalConfig()
    both = {("gt", k): m for k, m in gt.items()}
    both.update({("pred", k): m for k, m in pred.items() if k in gt})
    if frames is not None:
        both = _cull_all(both, frames, cfg.tau)
    rows, meshes, missing, unseen = {}, {}, [], []
    for k in sorted(gt):
        g, p = both[("gt", k)], both.get(("pred", k))
        if len(g.faces) == 0 or g.area <= 0:
            unseen.append(k)
            continue
        if p is None:
            missing.append(k)
            continue
        if cfg.crop:
            p = crop_to_oriented_box(p, g)
        ok = len(p.faces) > 0 and p.area > 0
        if cfg.n_points == 0:
            m = surface_metrics(p, g, cfg.thresholds)
        else:
            g_pts = sample_points(g, cfg.n_points, cfg.seed)
            p_pts = sample_points(p, cfg.n_points, cfg.seed + 1) if ok else np.zeros((0, 3))
            m = point_metrics(p_pts, g_pts, cfg.thresholds)
        rows[k] = {**m, "gt_faces": int(len(g.faces)), "pred_faces": int(len(p.faces))}
        meshes[k] = (p, g)
    mean = {}
    if rows:
        for name in next(iter(rows.values())):
            if not name.endswith("_faces"):
                mean[name] = float(np.mean([r[name] for r in rows.values()]))
    extra = sorted(k for k in pred if k not in gt)
    return {
        "objects": rows,
        "mean": mean,
        "n_objects": len(rows),
        "missing": missing,
        "unseen": unseen,
        "extra": extra,
        "meshes": meshes,
    }


def match_by_geometry(pred: dict, gt: dict, min_iou: float = 0.1) -> dict:
    """Map ids → ground-truth ids, one to one: the Hungarian assignment on the overlap (IoU)
    of the meshes' axis-aligned boxes, pairs under ``min_iou`` left unmatched. A map object
    whose box overlaps no ground-truth object's is not in the result (it stays ``extra``)."""
    from scipy.optimize import linear_sum_assignment

    p_ids, g_ids = sorted(pred), sorted(gt)
    if not p_ids or not g_ids:
        return {}

    def box(m):
        v = np.asarray(m.vertices, np.float64)
        return (v.min(0), v.max(0)) if len(v) else (np.zeros(3), np.zeros(3))

    pb, gb = [box(pred[k]) for k in p_ids], [box(gt[k]) for k in g_ids]
    iou = np.zeros((len(p_ids), len(g_ids)))
    for a, (p0, p1) in enumerate(pb):
        for b, (g0, g1) in enumerate(gb):
            inter = np.prod(np.clip(np.minimum(p1, g1) - np.maximum(p0, g0), 0, None))
            union = np.prod(p1 - p0) + np.prod(g1 - g0) - inter
            iou[a, b] = inter / union if union > 0 else 0.0
    rows, cols = linear_sum_assignment(-iou)
    return {p_ids[a]: g_ids[b] for a, b in zip(rows, cols) if iou[a, b] >= min_iou}


_RAMP = np.array([[0.230, 0.299, 0.754], [0.865, 0.865, 0.865], [0.706, 0.016, 0.150]])
"""Diverging blue → grey → red stops (Moreland's cool-warm end and middle colours)."""


def error_colors(dist: np.ndarray, vmax: float = 0.02) -> np.ndarray:
    """Distances (N,) in metres → (N, 3) float colours in [0, 1]: 0 blue, vmax/2 grey, ≥ vmax red.

    Piecewise linear between the three stops of ``_RAMP`` over t = clip(d / vmax, 0, 1).
    """
    if not vmax > 0:
        raise ValueError(f"vmax must be > 0, got {vmax}")
    dist = np.asarray(dist, np.float64)
    check_shape(dist, ("N",), "dist")
    t = np.clip(dist / vmax, 0.0, 1.0) * 2.0
    i = np.minimum(t.astype(np.int64), 1)
    f = (t - i)[:, None]
    return ((1 - f) * _RAMP[i] + f * _RAMP[i + 1]).astype(np.float32)


def vertex_errors(mesh, other, n_points: int = 50000, seed: int = 0) -> np.ndarray:
    """Distance (V,) in metres from each vertex of ``mesh`` to the surface of ``other``,
    approximated by the nearest of ``n_points`` points sampled on ``other`` (scipy KD-tree);
    inf when ``other`` is empty."""
    from scipy.spatial import cKDTree

    if len(other.faces) == 0 or other.area <= 0:
        return np.full(len(mesh.vertices), np.inf)
    d, _ = cKDTree(sample_points(other, n_points, seed)).query(np.asarray(mesh.vertices))
    return d
