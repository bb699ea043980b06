"""Near-symmetric poses told apart by colour (issue 25 §1).

FPFH + RANSAC + ICP and the mask-reprojection test cannot tell a 0.49 × 0.51 × 0.40 m box from
itself turned 90° about the up axis or tipped on its side: every such pose puts the prior's
surface within a few centimetres of the observation (``benchmarks/retrieval_geometry.py``
measured the demo's box accepted tipped by 120°). Here an accepted pose T (library → scene) is
put against its near-symmetric alternatives and the one whose colours agree best with the
observation is kept:

1. **alternatives** (:func:`near_symmetries`): the 24 rotations of a cube (signed permutations
   of the axes, determinant 1: the quarter turns about the up axis, the flips, the tips onto a
   side) about the centre c of the prior's box, S = Tr(c) · R · Tr(−c), those that map the
   box's extents e onto themselves within ``tol`` · max(e) (|R| e ≈ e); the identity first.
   For a cube all 24, for a 2:1 box the 4 exact ones (identity and 180° about each axis).
2. **geometry** (:func:`disambiguate`): each T · S refined by point-to-plane ICP of the
   observed points onto the prior's (correspondences at 5, 1.5 and 0.4 voxels: the
   alternatives of a near-cube are off by up to half the extents' difference), and put to
   the paper's tests (ICP fitness ≥ 0.8 at ``fitness_distance`` voxels, ≥ 90 % of the prior's
   points inside the mask and not in front of the depth).
3. **colour** (:func:`colour_error`): the prior's coloured surface points, moved by a pose,
   projected into the frame; those landing on the object's mask within ``depth_tolerance``
   (2 cm) of the measured depth (seen, not hidden) compare their colour with the pixel's:
   the mean absolute difference over the three channels (colour in [0, 1]). At least
   ``min_points`` such points are needed.

Of the alternatives that pass the tests, the one of lowest colour error is kept when it beats
the accepted pose's error by more than ``margin`` (0.02: a grey box's poses all score alike and
the accepted pose stays, with ``ambiguous`` set: colour could not tell them apart).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from online.camera import backproject_depth, project
from online.o3dlog import logged

__all__ = [
    "SymmetryConfig",
    "cube_rotations",
    "near_symmetries",
    "colour_error",
    "disambiguate",
]


@dataclass
class SymmetryConfig:
    """Settings of :func:`disambiguate` (module docstring)."""

    tol: float = 0.25
    """Alternatives: rotations that keep each box extent within this share of the largest."""
    margin: float = 0.02
    """An alternative replaces the accepted pose when its colour error is lower by more."""
    depth_tolerance: float = 0.02
    """Metres: a prior point counts for colour when within this of the measured depth."""
    min_points: int = 50
    """Fewest seen points for a colour error (else the pose has none and is not chosen)."""


def cube_rotations() -> list[np.ndarray]:
    """The 24 rotations (3, 3) that map the axes onto signed axes, the identity first."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            R = np.zeros((3, 3))
            R[np.arange(3), perm] = signs
            if np.linalg.det(R) > 0:
                out.append(R)
    out.sort(key=lambda R: -np.trace(R))  # the identity (trace 3) first
    return out


def near_symmetries(points: np.ndarray, tol: float = 0.25) -> list[np.ndarray]:
    """Transforms S (4, 4) about the centre of the box of ``points`` (M, 3), the prior's
    surface in its frame, whose rotation keeps the box's extents within ``tol`` · the largest
    (module docstring, step 1). The identity first."""
    pts = np.asarray(points, np.float64)
    lo, hi = pts.min(0), pts.max(0)
    c, e = (lo + hi) / 2.0, hi - lo
    out = []
    for R in cube_rotations():
        if np.abs(np.abs(R) @ e - e).max() <= tol * e.max():
            S = np.eye(4)
            S[:3, :3], S[:3, 3] = R, c - R @ c
            out.append(S)
    return out


def colour_error(
    points: np.ndarray,
    colors: np.ndarray,
    T: np.ndarray,
    frame,
    mask: np.ndarray,
    depth_tolerance: float = 0.02,
    min_points: int = 50,
) -> tuple[float | None, int]:
    """Mean absolute colour difference between the prior's points (M, 3), colours (M, 3) in
    [0, 1], moved by T (library → scene), and the frame's pixels they land on, over the points
    on ``mask`` within ``depth_tolerance`` of the measured depth. Returns (error or None when
    fewer than ``min_points`` points count, the count)."""
    P = np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]
    uv, z = project(P, frame.K, frame.T_world_cam)
    H, W = np.shape(frame.depth)
    u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
    ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    ok[ok] = mask[v[ok], u[ok]]
    d = np.asarray(frame.depth)
    ok[ok] = np.abs(z[ok] - d[v[ok], u[ok]]) <= depth_tolerance
    n = int(ok.sum())
    if n < min_points:
        return None, n
    obs = np.asarray(frame.color, np.float64)[v[ok], u[ok]]
    return float(np.abs(np.asarray(colors, np.float64)[ok] - obs).mean()), n


def _refine(obs: np.ndarray, pts: np.ndarray, T: np.ndarray, reg) -> tuple[np.ndarray, float]:
    """Point-to-plane ICP of the observed points onto the prior's, from pose T (library →
    scene). Returns the refined T and the fitness at ``fitness_distance`` voxels."""
    import open3d as o3d

    r = o3d.pipelines.registration
    v = reg.voxel
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obs)).voxel_down_sample(v)
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(v)
    for pc in (src, tgt):
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
    M = np.linalg.inv(T)  # scene → library, as check_prior registers
    for dist in (5 * v, 1.5 * v, 0.4 * v):
        M = r.registration_icp(src, tgt, dist, M, r.TransformationEstimationPointToPlane())
        M = np.asarray(M.transformation)
    ev = r.evaluate_registration(src, tgt, reg.fitness_distance * v, M)
    return np.linalg.inv(M), float(ev.fitness)


@logged
def disambiguate(
    iid: int,
    frame,
    points: np.ndarray,
    colors: np.ndarray,
    T: np.ndarray,
    reg=None,
    cfg: SymmetryConfig | None = None,
) -> tuple[np.ndarray, dict]:
    """The accepted pose T (library → scene) of object ``iid`` in ``frame`` against its
    near-symmetric alternatives (module docstring). ``points``, ``colors`` (M, 3): the prior's
    surface in its frame, colours in [0, 1]. Returns (the pose kept, a record: ``alternatives``
    (each: rotation index, fitness, mask ratio, passed, colour error, seen points), ``chosen``
    (index into them, 0: the accepted pose), ``ambiguous``)."""
    from online.register import RegistrationConfig, reprojection_ratio

    reg = reg or RegistrationConfig()
    cfg = cfg or SymmetryConfig()
    depth = np.asarray(frame.depth)
    mask = np.asarray(frame.instances) == iid  # holes stay in: unknown (reprojection_ratio)
    obs = backproject_depth(np.where(mask & (depth > 0), depth, 0.0), frame.K, frame.T_world_cam)
    pts = np.asarray(points, np.float64)
    alts = []
    for k, S in enumerate(near_symmetries(pts, cfg.tol)):
        if k == 0:
            Tk, fit = np.asarray(T, np.float64), None  # the accepted pose, as accepted
        else:
            Tk, fit = _refine(obs, pts, np.asarray(T) @ S, reg)
        moved = pts @ Tk[:3, :3].T + Tk[:3, 3]
        ratio = reprojection_ratio(
            moved, depth, mask, frame.K, frame.T_world_cam, reg.depth_tolerance, reg.mask_pixels
        )
        passed = k == 0 or (fit >= reg.fitness_min and ratio >= reg.mask_ratio_min)
        err, n = colour_error(pts, colors, Tk, frame, mask, cfg.depth_tolerance, cfg.min_points)
        alts.append(
            {
                "index": k,
                "fitness": None if fit is None else round(fit, 4),
                "mask_ratio": round(ratio, 4),
                "passed": bool(passed),
                "colour_error": None if err is None else round(err, 4),
                "seen_points": n,
                "T": Tk,
            }
        )
    scored = [a for a in alts if a["passed"] and a["colour_error"] is not None]
    chosen, ambiguous = 0, False
    if scored and alts[0]["colour_error"] is not None:
        best = min(scored, key=lambda a: a["colour_error"])
        if best["colour_error"] < alts[0]["colour_error"] - cfg.margin:
            chosen = best["index"]
        others = [a for a in scored if a["index"] != chosen]
        ref = alts[chosen]["colour_error"]
        ambiguous = any(a["colour_error"] <= ref + cfg.margin for a in others)
    T_out = alts[chosen]["T"]
    for a in alts:
        del a["T"]
    return T_out, {"alternatives": alts, "chosen": chosen, "ambiguous": ambiguous}
