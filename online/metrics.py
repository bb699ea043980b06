"""Mesh reconstruction metrics (vMAP's protocol), used by the fit stage and the online evaluation.

From N points sampled uniformly on each surface (P on the reconstruction, G on the ground
truth) and scipy KD-trees:

    accuracy     = mean_{p ∈ P} min_{g ∈ G} ‖p − g‖        (cm)
    completion   = mean_{g ∈ G} min_{p ∈ P} ‖g − p‖        (cm)
    CR@τ         = |{g ∈ G : min_p ‖g − p‖ < τ}| / |G|     (τ = 1 cm, 5 cm; in %)

vMAP crops the reconstruction to the ground-truth box enlarged by 1/0.9 first
(:func:`crop_to_box`); no culling here (:mod:`online.evaluate` culls unseen parts).
"""

from __future__ import annotations

import numpy as np

__all__ = ["sample_points", "point_metrics", "mesh_metrics", "crop_to_box"]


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
    if pred.ndim != 2 or pred.shape[1] != 3 or gt.ndim != 2 or gt.shape[1] != 3:
        raise ValueError(f"pred and gt must be (N, 3) point sets, got {pred.shape}, {gt.shape}")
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
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"box_min and box_max must be (3,), got {lo.shape}, {hi.shape}")
    c = (lo + hi) / 2
    h = (hi - lo) / 2 * enlarge
    inside = np.all(np.abs(mesh.vertices - c) <= h, axis=1)
    keep = inside[mesh.faces].all(axis=1)
    out = mesh.submesh([np.flatnonzero(keep)], append=True) if keep.any() else mesh.copy()
    if not keep.any():
        out.update_faces(np.zeros(len(mesh.faces), bool))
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

    Args: crop: crop ``pred`` to ``gt``'s box enlarged by 1/0.9 first.
    """
    if crop:
        pred = crop_to_box(pred, gt.bounds[0], gt.bounds[1])
    gt_pts = sample_points(gt, n_points, seed)
    pred_pts = sample_points(pred, n_points, seed + 1) if len(pred.faces) else np.zeros((0, 3))
    return point_metrics(pred_pts, gt_pts, thresholds)
