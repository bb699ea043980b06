"""Where a library prior sits: a pose searched over every view of the object, not one (issue 25).

The paper registers a prior to one frame (:func:`online.register.check_prior`: FPFH + RANSAC
+ ICP, fitness ≥ 0.8, ≥ 90 % of the prior's points inside the mask). A box, a bin or a table
has several poses that pass those tests in one view (``benchmarks/retrieval_geometry.py``
measured the demo's box accepted tipped by 120°, placed 4 cm off); the map then loses what
the camera saw. Here every keyframe of the object so far (:class:`ObjectViews`) takes part:

1. **hypotheses**: the single-view RANSAC pose (as the paper) and RANSAC on the fused views,
   each with the 24 quarter-turn rotations of the prior's box about its centre (the flips and
   the tips onto a side), the principal axes of the fused observation matched to the prior's
   (the 24 signed axis assignments) and the 60 rotations of the icosahedral group (evenly over
   all rotations: RANSAC on a small object's few points may find nothing), these two with the
   prior's centre on the observation's, all refined by point-to-plane ICP of the fused
   observation onto the prior (correspondences at 5, 1.5, 0.4 coarse voxels, then 1.5 and 0.4
   fine voxels).
2. **score** (:func:`pose_cost`), over every view: *explained*, the share of observed points
   within ``inlier`` of the placed prior's surface; *violated*, the share of the prior's
   points that lie in front of a measured depth by more than ``tolerance`` at every pixel
   within one of theirs (the camera saw through them: free space says the prior is not there;
   points hidden behind a surface, off the image or on pixels without depth say nothing).
   cost = (1 − explained) + violated.
3. **decision**: the cheapest pose is accepted when explained ≥ ``explained_min`` and
   violated ≤ ``violated_max`` and its colours agree with the views' (mean absolute difference
   ≤ ``colour_max``); but when another pose that places the surface elsewhere (mean
   surface distance > ``distinct``) costs within ``margin`` of it, colour decides
   (:func:`online.symmetry.colour_error` in every view, lower by ``colour_margin``), and when
   colour cannot either, nothing is accepted yet (``ambiguous``): the next keyframe tries again
   with one view more. Poses that differ only by a symmetry of the prior (a round table turned
   about its axis) place the surface alike and are not rivals.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from online.camera import backproject_depth, project
from online.o3dlog import logged

__all__ = [
    "PoseSearchConfig",
    "ObjectViews",
    "pose_cost",
    "prior_surface",
    "refine_pose",
    "search_pose",
    "surface_distance",
]


@dataclass
class PoseSearchConfig:
    """Settings of :func:`search_pose` (module docstring)."""

    fine_voxel: float = 0.01
    """Metres: the fused observation and the prior are down-sampled at this for the final ICP
    and the score."""
    inlier: float = 0.01
    """Metres: an observed point within this of the placed prior's surface (its tangent plane
    at the nearest point) is explained."""
    tolerance: float = 0.03
    """Metres: a prior point this far in front of the measured depth (at every pixel within one
    of its own) is a violation."""
    explained_min: float = 0.9
    """Accept only when at least this share of the observed points is explained. Measured: an
    object's own prior explains 0.91-1.0 of the demo's objects (``make demo``), a wrong one
    (the test scene's cow placed on the bunny) 0.80: the paper's 0.8 fitness would take it."""
    violated_max: float = 0.1
    """Accept only when at most this share of the prior's points in view violates free space."""
    margin: float = 0.05
    """A rival pose whose cost is within this of the best's makes the choice ambiguous."""
    distinct: float = 0.01
    """Metres: two poses are rivals when the prior's surface under them is this far apart
    (mean of the nearest distances, both ways) and farther than half the coarse voxel (one
    pixel footprint of the observation: nearer, depth cannot tell them apart)."""
    same_deg: float = 2.0
    """Converged poses within this rotation and ``same_m`` at the prior's centre are one."""
    same_m: float = 0.005
    """Metres: see ``same_deg``."""
    colour_margin: float = 0.1
    """Colour breaks a tie when a pose's mean colour error is lower than another's by this share
    of it."""
    colour_max: float = 0.2
    """Accept only when the placed prior's colours differ from the seen ones by at most this
    (mean absolute difference, colours in [0, 1]; the demo's objects' own priors: 0.015-0.09).
    The shortlist's colour histograms already keep most look-alikes of other colours out; this
    is the test on the pose itself."""
    max_views: int = 8
    """The newest this many views of the object are kept and scored."""
    max_points: int = 4000
    """Prior points kept (evenly strided) for the score."""


@dataclass
class ObjectViews:
    """The views of one object so far, each cropped to its mask's rectangle grown by ``pad``
    pixels (depth of every pixel kept: free space needs it): what :func:`search_pose` scores."""

    pad: int = 8
    views: list = field(default_factory=list)
    """(colour (h, w, 3) float32, depth (h, w), mask (h, w) bool, K (3, 3), T_world_cam (4, 4))."""

    def add(self, frame, iid: int, keep: int = 8) -> None:
        """Add object ``iid``'s view in ``frame`` (an :class:`~online.sequences.Frame`)."""
        mask = np.asarray(frame.instances) == iid
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        if not len(rows):
            return
        H, W = mask.shape
        y0, y1 = max(0, rows[0] - self.pad), min(H, rows[-1] + self.pad + 1)
        x0, x1 = max(0, cols[0] - self.pad), min(W, cols[-1] + self.pad + 1)
        K = np.array(frame.K, np.float64)
        K[0, 2] -= x0
        K[1, 2] -= y0
        col = np.asarray(frame.color)[y0:y1, x0:x1]
        col = col / 255.0 if col.dtype == np.uint8 else col
        depth = np.asarray(frame.depth, np.float32)[y0:y1, x0:x1]
        T = np.asarray(frame.T_world_cam, np.float64)
        self.views.append((np.asarray(col, np.float32), depth, mask[y0:y1, x0:x1], K, T))
        del self.views[:-keep]

    def points(self) -> np.ndarray:
        """(N, 3) world points of every view's mask pixels with depth."""
        pts = [
            backproject_depth(np.where(m & (d > 0), d, 0.0), K, T) for _, d, m, K, T in self.views
        ]
        return np.concatenate(pts) if pts else np.zeros((0, 3))


def _down(points: np.ndarray, voxel: float, normals: bool = True):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pc = pc.voxel_down_sample(voxel)
    if normals:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
    return pc


def prior_surface(points: np.ndarray, voxel: float):
    """The prior's surface as :func:`pose_cost` and :func:`surface_distance` use it: points
    (M, 3) down-sampled at ``voxel``, as (cKDTree, normals (M', 3))."""
    from scipy.spatial import cKDTree

    pc = _down(points, voxel)
    return cKDTree(np.asarray(pc.points)), np.asarray(pc.normals)


def surface_distance(
    surface, T_a: np.ndarray, T_b: np.ndarray, cap: float = 0.1, quantile: float | None = None
) -> float:
    """Mean distance (metres) of the prior's surface placed by T_a from the same surface placed
    by T_b (4, 4), point to tangent plane at the nearest point (so two samplings of one surface
    are 0 apart), each distance capped at ``cap``; with ``quantile`` (0..1) that quantile of the
    distances instead of their mean (a turn of a few degrees keeps the mean small but moves
    the far corners off the surface); ``surface``: :func:`prior_surface`."""
    tree, normals = surface
    p = tree.data
    q = p @ (T_b[:3, :3].T @ T_a[:3, :3]).T + T_b[:3, :3].T @ (T_a[:3, 3] - T_b[:3, 3])
    d, j = tree.query(q, distance_upper_bound=cap)
    out = np.full(len(q), cap)
    hit = np.isfinite(d)
    out[hit] = np.minimum(np.abs(np.sum((q[hit] - p[j[hit]]) * normals[j[hit]], axis=1)), cap)
    return float(out.mean() if quantile is None else np.quantile(out, quantile))


def pose_cost(
    obs: np.ndarray, surface, prior_pts: np.ndarray, T: np.ndarray, views, cfg: PoseSearchConfig
) -> dict:
    """explained, violated and cost of pose T (library → world) (module docstring, step 2).
    ``obs`` (N, 3): the fused observation (world); ``surface``: (cKDTree of the prior's
    surface points in its frame, their normals (M, 3)): an observed point is explained when
    within 3 ``fine_voxel`` of a surface point and within ``inlier`` of its tangent plane (so
    the score does not depend on how densely the prior is sampled); ``prior_pts`` (M', 3) in
    its frame: the points tested against free space."""
    from scipy.ndimage import minimum_filter

    tree, normals = surface
    q = (np.asarray(obs, np.float64) - T[:3, 3]) @ T[:3, :3]  # T⁻¹ · obs: the prior's frame
    d, j = tree.query(q, distance_upper_bound=3 * cfg.fine_voxel)
    hit = np.isfinite(d)
    plane = np.abs(np.sum((q[hit] - tree.data[j[hit]]) * normals[j[hit]], axis=1))
    explained = float((plane <= cfg.inlier).sum() / len(q)) if len(q) else 0.0
    P = prior_pts @ T[:3, :3].T + T[:3, 3]
    bad = in_view = 0
    for _, depth, _, K, Tc in views:
        uv, z = project(P, K, Tc)
        h, w = depth.shape
        u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        ok = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        near = minimum_filter(np.asarray(depth, np.float64), size=3, mode="nearest")
        in_view += int(ok.sum())
        bad += int((z[ok] < near[v[ok], u[ok]] - cfg.tolerance).sum())
    violated = bad / max(in_view, 1)
    return {"explained": explained, "violated": violated, "cost": (1 - explained) + violated}


def _icp(src, tgt, T_obs_to_lib: np.ndarray, dists) -> np.ndarray:
    import open3d as o3d

    r = o3d.pipelines.registration
    M = np.asarray(T_obs_to_lib, np.float64)
    for dist in dists:
        res = r.registration_icp(src, tgt, dist, M, r.TransformationEstimationPointToPlane())
        if res.fitness > 0:  # no correspondences: Open3D returns the identity, keep M
            M = np.asarray(res.transformation)
    return M


def _beats(a: float, b: float, cfg: PoseSearchConfig) -> bool:
    """Whether colour error a is lower than b by ``colour_margin`` of b and by 0.002 (colours
    in [0, 1]: two poses of an evenly coloured object differ by noise)."""
    return bool(a < b * (1 - cfg.colour_margin) and a < b - 0.002)


def _same(A: np.ndarray, B: np.ndarray, centre: np.ndarray, cfg: PoseSearchConfig) -> bool:
    """Whether poses A and B (4, 4) are one (``same_deg``, ``same_m``): a cube turned a
    quarter is another pose, though it puts the surface in the same place (colour may tell)."""
    cos = (np.trace(A[:3, :3] @ B[:3, :3].T) - 1.0) / 2.0
    moved = np.linalg.norm((A[:3, :3] - B[:3, :3]) @ centre + A[:3, 3] - B[:3, 3])
    return bool(np.degrees(np.arccos(np.clip(cos, -1, 1))) < cfg.same_deg and moved < cfg.same_m)


def _pca_rotations(obs: np.ndarray, prior: np.ndarray):
    """Rotations (library → world) that put the prior's principal axes on the observation's,
    every signed assignment (24)."""
    from online.symmetry import cube_rotations

    def axes(x):
        x = x - x.mean(0)
        _, vecs = np.linalg.eigh(x.T @ x / len(x))
        return vecs if np.linalg.det(vecs) > 0 else vecs * np.array([1, 1, -1])

    A, B = axes(obs), axes(prior)
    return [A @ R @ B.T for R in cube_rotations()]


@logged
def search_pose(
    prior_pts: np.ndarray,
    prior_colors: np.ndarray | None,
    views: ObjectViews,
    coarse_voxel: float,
    seeds: list[np.ndarray],
    cfg: PoseSearchConfig | None = None,
) -> dict:
    """The pose of a prior (points (M, 3) in its frame, colours (M, 3) in [0, 1] or None) among
    the object's ``views`` (module docstring). ``seeds``: poses (library → world) found already
    (e.g. :func:`online.register.register` on one view); RANSAC on the fused views is added.

    Returns: accepted, ambiguous, T_scene_lib (4, 4) or None, explained, violated, cost,
    hypotheses (count), rivals (cost and surface distance of the near-tied distinct poses),
    reason (when not accepted)."""
    from scipy.spatial import cKDTree

    from online.register import RegistrationConfig, _cloud, _ransac_icp
    from online.symmetry import near_symmetries

    cfg = cfg or PoseSearchConfig()
    obs = views.points()
    pts = np.asarray(prior_pts, np.float64)
    if len(obs) < 10 or len(pts) < 10:
        return {
            "accepted": False,
            "ambiguous": False,
            "T_scene_lib": None,
            "reason": f"too few points: {len(obs)} observed, {len(pts)} on the prior",
        }
    step = max(1, len(pts) // cfg.max_points)
    pts_s = pts[::step]
    cols_s = None if prior_colors is None else np.asarray(prior_colors, np.float64)[::step]
    lo, hi = pts.min(0), pts.max(0)
    # the coarse stages at the observation's resolution, but with ten voxels across the object
    v = max(min(coarse_voxel, 0.1 * float((hi - lo).max())), cfg.fine_voxel)
    oc, pc = _down(obs, v), _down(pts, v)
    of, pf = _down(obs, cfg.fine_voxel), _down(pts, cfg.fine_voxel)
    hyps = [np.asarray(s, np.float64) for s in seeds if s is not None]
    reg = RegistrationConfig(voxel=v)
    try:
        s1, f1 = _cloud(obs, v)
        s2, f2 = _cloud(pts, v)
        res = _ransac_icp(obs, pts, s1, s2, f1, f2, reg)
        hyps.append(np.linalg.inv(res.T_target_source))
    except ValueError:
        pass
    c_obs = obs.mean(0)
    c_lib = (lo + hi) / 2
    starts = []
    for T in hyps:
        starts += [T @ S for S in near_symmetries(pts, tol=np.inf)]
    from scipy.spatial.transform import Rotation

    spread = list(Rotation.create_group("I").as_matrix())  # 60 rotations evenly over SO(3)
    for R in _pca_rotations(np.asarray(oc.points), np.asarray(pc.points)) + spread:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c_obs - R @ c_lib
        starts.append(T)
    surface = (cKDTree(np.asarray(pf.points)), np.asarray(pf.normals))  # = prior_surface
    obs_f = np.asarray(of.points)
    scored = []
    for T0 in starts:
        M = _icp(oc, pc, np.linalg.inv(T0), (5 * v, 1.5 * v, 0.4 * v))
        M = _icp(of, pf, M, (1.5 * cfg.fine_voxel, 0.4 * cfg.fine_voxel))
        if not np.isfinite(M).all():
            continue
        T = np.linalg.inv(M)
        scored.append((pose_cost(obs_f, surface, pts_s, T, views.views, cfg), T))
    scored.sort(key=lambda s: s[0]["cost"])
    near = []  # distinct converged poses within the margin of the cheapest
    for s, T in scored:
        if s["cost"] > scored[0][0]["cost"] + cfg.margin:
            break
        if not any(_same(T, T2, c_lib, cfg) for _, T2 in near):
            near.append((s, T))
    distinct = max(cfg.distinct, 0.5 * v)  # below one pixel footprint depth cannot tell
    colours = [_colour(pts_s, cols_s, T, views) if cols_s is not None else None for _, T in near]
    chosen, by_colour = 0, False
    if len(near) > 1 and None not in colours:
        i = int(np.argmin(colours))
        if _beats(colours[i], colours[0], cfg):
            chosen, by_colour = i, True
    s_c, T_c = near[chosen]
    rivals = []
    for j, (s, T) in enumerate(near):
        if j == chosen:
            continue
        d = surface_distance(surface, T_c, T)
        beaten = None not in (colours[j], colours[chosen]) and _beats(
            colours[chosen], colours[j], cfg
        )
        if d > distinct and not beaten:
            rivals.append(
                {
                    "cost": round(s["cost"], 4),
                    "surface_cm": round(100 * d, 2),
                    "colour_error": None if colours[j] is None else round(colours[j], 4),
                }
            )
    out = {
        **{k: round(s_c[k], 4) for k in ("explained", "violated", "cost")},
        "hypotheses": len(scored),
        "near": len(near),
        "chosen_by_colour": by_colour,
        "colour_errors": [None if c is None else round(c, 4) for c in colours],
        "rivals": rivals,
        "T_scene_lib": T_c,
        "ambiguous": bool(rivals),
        "alternatives_T": [T for _, T in near],
    }
    passed = out["explained"] >= cfg.explained_min and out["violated"] <= cfg.violated_max
    colour = colours[chosen]
    looks = colour is None or colour <= cfg.colour_max
    out["accepted"] = bool(passed and looks and not out["ambiguous"])
    if not passed:
        out["reason"] = (
            f"explained {out['explained']:.2f} (need {cfg.explained_min}), "
            f"violated {out['violated']:.2f} (at most {cfg.violated_max})"
        )
    elif not looks:
        out["reason"] = f"colour error {colour:.3f} (at most {cfg.colour_max}): another object"
    elif out["ambiguous"]:
        out["reason"] = f"ambiguous: {len(rivals)} other placement(s) as good, colour does not tell"
    return out


def _colour(pts, cols, T, views) -> float | None:
    """Mean colour error of the prior at T over the views (points seen in each)."""
    from types import SimpleNamespace

    from online.symmetry import colour_error

    errs, ns = [], []
    for col, depth, mask, K, Tc in views.views:
        f = SimpleNamespace(K=K, T_world_cam=Tc, depth=depth, color=col)
        e, n = colour_error(pts, cols, T, f, mask, 0.02, 20)
        if e is not None:
            errs.append(e * n)
            ns.append(n)
    return float(sum(errs) / sum(ns)) if ns else None


def refine_pose(
    prior_pts: np.ndarray,
    views: ObjectViews,
    T: np.ndarray,
    cfg: PoseSearchConfig | None = None,
    surface=None,
    max_move: float = 0.03,
    max_turn: float = 5.0,
) -> dict | None:
    """Pose T (library → world) of an accepted prior refined by point-to-plane ICP of every
    view's points onto it (correspondences at 1.5 and 0.4 ``fine_voxel``). Returns
    T_scene_lib, moved_cm, turned_deg and the cost before and after (:func:`pose_cost` over the
    views) when the refined pose costs no more and moves less than ``max_move`` metres (at
    the prior's centre) and ``max_turn`` degrees; else None (a jump is not a refinement)."""
    cfg = cfg or PoseSearchConfig()
    obs = views.points()
    pts = np.asarray(prior_pts, np.float64)
    if len(obs) < 10 or len(pts) < 10:
        return None
    surface = surface or prior_surface(pts, cfg.fine_voxel)
    v = cfg.fine_voxel
    of, pf = _down(obs, v), _down(pts, v)
    M = _icp(of, pf, np.linalg.inv(T), (1.5 * v, 0.4 * v))
    if not np.isfinite(M).all():
        return None
    T2 = np.linalg.inv(M)
    c = (pts.min(0) + pts.max(0)) / 2
    moved = float(np.linalg.norm((T2[:3, :3] - T[:3, :3]) @ c + T2[:3, 3] - T[:3, 3]))
    cos = (np.trace(T2[:3, :3] @ T[:3, :3].T) - 1.0) / 2.0
    turned = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    obs_f = np.asarray(of.points)
    step = max(1, len(pts) // cfg.max_points)
    before = pose_cost(obs_f, surface, pts[::step], T, views.views, cfg)["cost"]
    after = pose_cost(obs_f, surface, pts[::step], T2, views.views, cfg)["cost"]
    if after > before + 1e-3 or moved > max_move or turned > max_turn:
        return None
    return {
        "T_scene_lib": T2,
        "moved_cm": round(100 * moved, 3),
        "turned_deg": round(turned, 3),
        "cost_before": round(before, 4),
        "cost_after": round(after, 4),
    }
