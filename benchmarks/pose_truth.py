"""How far an estimated object pose is from the true one, up to the object's own symmetries.

A bin turned about its axis, or a table turned 180°, looks exactly as it did: no sensor and no
method can tell those poses apart, so an error measured against one of them is not an error of
the method. As BOP's pose errors (Hodaň et al., 2020) do, the error is the smallest over the
poses the object's symmetries make equivalent; the symmetries are those of the **true object**
(the scene's own mesh with its colours, :func:`object_symmetries`), not of the learned prior
(a learned surface is round only to its own error, a few millimetres).

* :func:`pose_error`: rotation (°) and translation (cm, at the library entry's box centre) of
  an estimate against the ground truth, the worst box corner, the mean distance between the
  prior's surface placed by both, and, given the object's symmetries, the same up to them.
* :func:`object_symmetries`: rotations S of the world about the object's surface centroid with
  S(object) = object: 95 % of surface samples land within ``tol`` (3 mm) of the surface (point
  to tangent plane; a feature smaller than 2.5 % of the surface, a small handle, is not seen)
  and no more than 1 % of them change colour by more than ``colour_tol`` (0.1 in a channel;
  a camera's noise stays below it, a label turned a few degrees does not). Candidates: the 24
  quarter turns of three frames (the world's axes, the surface's principal axes, its oriented
  bounding box) and turns of 2° about each of their nine axes. 3 mm: below an RGB-D camera's depth noise at a metre, a third of the 1 cm
  bar; a 2° turn of a 0.3 m box moves 90 % of its sides by more than 4 mm and is not one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["object_symmetries", "pose_error", "symmetric_error"]


def _angle(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def pose_error(
    T_est: np.ndarray,
    T_gt: np.ndarray,
    box_world: np.ndarray,
    points: np.ndarray | None = None,
    symmetries: list | None = None,
) -> dict:
    """Rotation (degrees) and translation (cm) error of pose T_est (library → world) against
    T_gt, measured on the library entry's box: ``box_world`` (2, 3), the box under the ground
    truth (``Library.info(id).box``); ``translation_cm`` at its centre, ``corner_max_cm`` the
    worst of its 8 corners. With ``points`` (M, 3), the prior's surface in its own frame, also
    ``surface_cm``: the mean distance between that surface placed by the two poses (both ways,
    averaged). With ``symmetries`` (:func:`object_symmetries`, world frame), also the error up
    to them (:func:`symmetric_error`)."""
    T_est, T_gt = np.asarray(T_est, np.float64), np.asarray(T_gt, np.float64)
    lo, hi = np.asarray(box_world, np.float64)
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1).T
    pts = np.vstack([(lo + hi) / 2.0, corners])
    can = (pts - T_gt[:3, 3]) @ T_gt[:3, :3]  # T_gt⁻¹ · p: the points in the entry's own frame
    moved = can @ T_est[:3, :3].T + T_est[:3, 3]
    d = np.linalg.norm(moved - pts, axis=1) * 100.0
    rot, trans = round(_angle(T_est[:3, :3] @ T_gt[:3, :3].T), 3), round(float(d[0]), 3)
    out = {
        "rotation_deg": rot,
        "translation_cm": trans,
        "corner_max_cm": round(float(d[1:].max()), 3),
        "within_5deg_1cm": bool(rot <= 5.0 and trans <= 1.0),  # as reported (rounded)
    }
    if symmetries is not None:
        out.update(symmetric_error(T_est, T_gt, can[0], symmetries))
    if points is not None and len(points):
        from scipy.spatial import cKDTree

        P = np.asarray(points, np.float64)
        P = P[np.random.default_rng(0).permutation(len(P))[:20000]]
        a = P @ T_est[:3, :3].T + T_est[:3, 3]
        b = P @ T_gt[:3, :3].T + T_gt[:3, 3]
        da, _ = cKDTree(b).query(a)
        db, _ = cKDTree(a).query(b)
        out["surface_cm"] = round(float(50.0 * (da.mean() + db.mean())), 3)
    return out


def symmetric_error(
    T_est: np.ndarray, T_gt: np.ndarray, centre: np.ndarray, symmetries: list
) -> dict:
    """The pose error up to the object's symmetries: of the poses S · T_gt (S (4, 4) in
    ``symmetries``, world frame, the identity among them), the one nearest T_est; its rotation
    (degrees) and how far the point ``centre`` (3,) of the entry's frame lands from where it
    puts it (cm), and whether both are within 5° and 1 cm (issue 25's bar)."""
    T_est, T_gt = np.asarray(T_est, np.float64), np.asarray(T_gt, np.float64)
    c = np.append(np.asarray(centre, np.float64), 1.0)
    best = None
    for S in symmetries:
        G = np.asarray(S, np.float64) @ T_gt
        ang = _angle(T_est[:3, :3] @ G[:3, :3].T)
        d = 100.0 * float(np.linalg.norm((T_est @ c)[:3] - (G @ c)[:3]))
        if best is None or ang + d < best[0] + best[1]:  # 1° weighs as 1 cm
            best = (ang, d)
    ang, d = best
    return {
        "rotation_sym_deg": round(ang, 3),
        "translation_sym_cm": round(d, 3),
        "within_sym_5deg_1cm": bool(round(ang, 3) <= 5.0 and round(d, 3) <= 1.0),
    }


def _candidates(frames: list[np.ndarray], step_deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    from online.symmetry import cube_rotations

    Rs = [F @ R @ F.T for F in frames for R in cube_rotations()]
    turns = np.radians(np.arange(step_deg, 360.0, step_deg))
    for F in frames:
        for k in range(3):
            Rs += list(Rotation.from_rotvec(turns[:, None] * F[:, k]).as_matrix())
    return np.asarray(Rs)


def object_symmetries(
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray | None = None,
    tol: float = 0.003,
    colour_tol: float = 0.1,
    step_deg: float = 2.0,
    samples: int = 8000,
) -> list[np.ndarray]:
    """The symmetries (4, 4), world frame, of an object's true mesh (module docstring):
    ``vertices`` (V, 3), ``faces`` (F, 3), ``colors`` (V, 3) in [0, 1] or uint8 (None: shape
    only). The identity first; candidates within 1° of one kept are the same symmetry."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
    pts, fi = trimesh.sample.sample_surface(mesh, samples, seed=0)
    nrm = mesh.face_normals[fi]
    col = None
    if colors is not None:
        vc = np.asarray(colors)[:, :3].astype(np.float64)
        vc = vc / 255.0 if np.asarray(colors).dtype == np.uint8 else vc
        bary = trimesh.triangles.points_to_barycentric(mesh.triangles[fi], pts)
        col = np.einsum("nk,nkc->nc", bary, vc[mesh.faces[fi]])
    w, cen = mesh.area_faces, mesh.triangles_center
    c = (w[:, None] * cen).sum(0) / w.sum()  # every symmetry of the surface keeps it
    x = cen - c
    _, pa = np.linalg.eigh((w[:, None] * x).T @ x / w.sum())
    obb = trimesh.bounds.oriented_bounds(mesh.vertices)[0][:3, :3].T
    Rs = _candidates([np.eye(3), pa, obb], step_deg)
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    far = max(3 * tol, 2.0 * np.sqrt(mesh.area / samples))  # beyond: off the surface

    def off(R, n):
        """Distance of the first n samples turned by R from the surface (point to tangent
        plane; off the surface, the distance itself) and their nearest samples."""
        q = (pts[:n] - c) @ R.T + c
        d, j = tree.query(q)
        plane = np.abs(np.sum((q - pts[j]) * nrm[j], axis=1))
        return np.where(d > far, d, plane), j

    keep = []
    for R in Rs:
        same = np.einsum("ij,kij->k", R, np.asarray(keep)) if keep else np.zeros(0)
        if (same > 1 + 2 * np.cos(np.radians(1.0))).any():
            continue
        if np.quantile(off(R, 500)[0], 0.9) > tol:  # a first look: most candidates fail here
            continue
        dist, j = off(R, len(pts))
        if np.quantile(dist, 0.95) > tol:
            continue
        if col is not None and (np.abs(col - col[j]).max(1) > colour_tol).mean() > 0.01:
            continue
        keep.append(R)
    if not keep or _angle(keep[0]) > 1e-6:  # the identity is always one
        keep.insert(0, np.eye(3))
    out = []
    for R in keep:
        S = np.eye(4)
        S[:3, :3], S[:3, 3] = R, c - R @ c
        out.append(S)
    return out
