"""Registration of a library object to an observed one: Open3D FPFH + RANSAC + point-to-plane ICP.

Paper §3.2: FPFH features, RANSAC and point-to-plane ICP from Open3D; a pose is kept when the ICP
``fitness`` ≥ 0.8 and at least 90 % of the registered object's points, projected into the current
camera, fall inside the object's mask with a depth not in front of the measured depth by more
than 2 cm. The recipe and its defaults are Open3D's documented ones (``docs``: voxel v,
normals radius 2v, FPFH radius 5v, RANSAC distance 1.5v, ICP distance 0.4v).

The paper does not say how a point is looked up in the mask; :func:`reprojection_ratio` takes
the mask pixels within ``mask_pixels`` (1) of the point's nearest pixel, as the mask is only
known at pixel centres: a point on the object's true silhouette rounds to a pixel outside the
mask half the time. At the paper's resolutions (Replica 1200 × 680, objects at 1–3 m, a few
mm per pixel) that band holds a negligible share of the points; in the demo's 480 px frames
from ~5 m (2 cm per pixel) the ground-truth mesh's own surface points, at the true pose,
pass the nearest-pixel lookup for only 65–98 % (docs/mapper.md), so a perfect prior would be rejected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from online.camera import backproject_depth, project
from online.o3dlog import logged
from online.sequences.frame import Frame
from online.shapes import check_shape


@dataclass
class RegistrationConfig:
    """Settings of :func:`register` and :func:`reprojection_ratio`."""

    voxel: float = 0.01
    """Voxel size v (metres) of the down-sampled clouds; radii follow Open3D's recipe."""
    fitness_min: float = 0.8
    """Minimum ICP fitness (inlier correspondences / source points) to accept."""
    mask_ratio_min: float = 0.9
    """Minimum fraction of reprojected points inside the mask and not in front of the depth."""
    depth_tolerance: float = 0.02
    """Tolerance (metres) of the reprojection depth test."""
    mask_pixels: int = 1
    """Pixel tolerance of the reprojection mask lookup (:func:`reprojection_ratio`): a point
    passes when a mask pixel within this many pixels (Chebyshev) of its nearest pixel holds a
    depth it is not in front of (0: the nearest pixel only)."""
    ransac_iterations: int = 100000
    """RANSAC max iterations."""
    ransac_confidence: float = 0.999
    """RANSAC confidence."""
    fitness_distance: float = 1.0
    """Fitness is evaluated at this many voxels: the share of source points within that distance
    of the target after ICP (ICP itself matches at 0.4 v, where two samplings of one surface
    rarely coincide, so its own fitness understates a perfect alignment)."""
    seed: int = 0
    """Open3D random seed (RANSAC is random; it runs on one thread, so the seed fixes it)."""
    restarts: int = 1
    """Registrations per candidate at most (:func:`check_prior`), seeds ``seed``, ``seed + 1``,
    …: the first that passes both tests is kept, else the one of best fitness. 1: the paper's
    one run. Measured: on 12 frames of the test scene's bunny (``tests/online/mapping/test_mapper.py``)
    with its right prior one run accepted 5, three runs 7; but with three runs geometry
    retrieval on the seed-3 scene accepted a wrong prior for one object and a prior for one
    object left out of the library (``benchmarks/retrieval_geometry.py``, before the scenes'
    bin had a wall and the shortlist a score filter), so more runs are more chances for a
    wrong pose to pass as well."""
    refine_voxel: float = 0.0
    """0: off. Else, after ICP at ``voxel``, point-to-plane ICP again on clouds down-sampled at
    this finer voxel r (matching at 1.5 r, then 0.4 r) for a finer final pose; the fitness is
    still evaluated at ``fitness_distance`` · ``voxel`` (the resolution of the observation that
    ``voxel`` was chosen for)."""


@dataclass
class RegistrationResult:
    """Outcome of one registration attempt."""

    T_target_source: np.ndarray
    """(4, 4) transform taking source (library object) points into the target (observed) frame."""
    fitness: float
    """Share of source points within ``fitness_distance`` voxels of the target."""
    inlier_rmse: float
    """RMSE of those inliers (metres)."""
    accepted: bool
    """Whether fitness passed (the reprojection test is separate: :func:`reprojection_ratio`)."""


def _cloud(points: np.ndarray, voxel: float):
    import open3d as o3d

    pts = check_shape(np.asarray(points, dtype=np.float64), ("N", 3), "points")
    if len(pts) < 10:
        raise ValueError(f"need at least 10 points to register, got {len(pts)}")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    )
    return pc, fpfh


@logged
def register(
    source: np.ndarray,
    target: np.ndarray,
    cfg: RegistrationConfig | None = None,
    seed: int | None = None,
):
    """Register ``source`` (N, 3) onto ``target`` (M, 3): global RANSAC on FPFH, then ICP
    (Open3D's random seed: ``seed``, default ``cfg.seed``).

    Returns: :class:`RegistrationResult`.
    """
    import open3d as o3d

    cfg = cfg or RegistrationConfig()
    o3d.utility.random.seed(cfg.seed if seed is None else seed)
    v = cfg.voxel
    src, fs = _cloud(source, v)
    tgt, ft = _cloud(target, v)
    return _ransac_icp(source, target, src, tgt, fs, ft, cfg)


def _ransac_icp(source, target, src, tgt, fs, ft, cfg: RegistrationConfig) -> RegistrationResult:
    """One global RANSAC on FPFH matches, then point-to-plane ICP (and the optional refine)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    v = cfg.voxel
    # One thread: Open3D's parallel RANSAC draws from one shared generator in whatever order
    # its threads run and stops on a shared estimate, so with several threads the seed does
    # not fix the result (Open3D issue #7475; measured: 2 outcomes in 8 seeded repeats on a
    # partial bunny view). On these clouds (a few thousand points) one thread costs no time.
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        ransac = reg.registration_ransac_based_on_feature_matching(
            src,
            tgt,
            fs,
            ft,
            True,
            1.5 * v,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
            ],
            reg.RANSACConvergenceCriteria(cfg.ransac_iterations, cfg.ransac_confidence),
        )
    finally:
        o3d.utility.set_max_threads(threads)
    icp = reg.registration_icp(
        src, tgt, 0.4 * v, ransac.transformation, reg.TransformationEstimationPointToPlane()
    )
    if cfg.refine_voxel > 0:
        r = cfg.refine_voxel
        src, tgt = (_cloud(p, r)[0] for p in (source, target))
        for dist in (1.5 * r, 0.4 * r):
            icp = reg.registration_icp(
                src, tgt, dist, icp.transformation, reg.TransformationEstimationPointToPlane()
            )
    T = np.asarray(icp.transformation).copy()
    ev = reg.evaluate_registration(src, tgt, cfg.fitness_distance * v, icp.transformation)
    return RegistrationResult(
        T, float(ev.fitness), float(ev.inlier_rmse), ev.fitness >= cfg.fitness_min
    )


def reprojection_ratio(
    points_world: np.ndarray,
    depth: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    tolerance: float = 0.02,
    pixels: int = 1,
) -> float:
    """Fraction of points p whose nearest pixel (u, v) has a mask pixel q within ``pixels``
    (Chebyshev: |q − (u, v)|_∞ ≤ ``pixels``) with z(p) ≥ D(q) − ``tolerance``.

    ``pixels`` = 0 is the plain test (inside ``mask`` at the nearest pixel, not in front of
    its depth); 1 absorbs the mask's pixel quantization (module docstring). A mask pixel
    without depth (D = 0) passes every point on it. Points behind the camera, or whose
    nearest pixel is farther than ``pixels`` outside the image, count as failures (they are
    not where the observation says the object is).

    Args: points_world (N, 3); depth (H, W) metres; mask (H, W) bool; K (3, 3); T_world_cam (4, 4).
    """
    depth = check_shape(np.asarray(depth, np.float64), ("H", "W"), "depth")
    mask = check_shape(np.asarray(mask, bool), depth.shape, "mask (the same as depth)")
    points_world = check_shape(np.asarray(points_world, np.float64), ("N", 3), "points_world")
    if pixels < 0:
        raise ValueError(f"pixels must be >= 0, got {pixels}")
    if len(points_world) == 0:
        return 0.0
    uv, z = project(points_world, K, T_world_cam)
    H, W = depth.shape
    p = int(pixels)
    # nearest depth each point may be behind: min of D over the mask pixels in the window
    d_min = np.pad(np.where(mask, depth, np.inf), p, constant_values=np.inf)  # (H + 2p, W + 2p)
    if p:
        from scipy.ndimage import minimum_filter

        d_min = minimum_filter(d_min, size=2 * p + 1, mode="constant", cval=np.inf)
    u, v = np.round(uv[:, 0]).astype(np.int64) + p, np.round(uv[:, 1]).astype(np.int64) + p
    inside = (z > 0) & (u >= 0) & (u < W + 2 * p) & (v >= 0) & (v < H + 2 * p)
    ok = np.zeros(len(z), bool)
    ok[inside] = z[inside] >= d_min[v[inside], u[inside]] - tolerance
    return float(ok.mean())


def check_prior(
    iid: int,
    prior,
    frame: Frame,
    reg=None,
    n_views: int = 8,
    points: np.ndarray | None = None,
) -> dict:
    """Register candidate ``prior`` (a :class:`~online.model.keyframes.PriorCandidate`) to
    object ``iid``'s observation in ``frame`` (a :class:`~online.sequences.Frame`):
    Open3D FPFH + RANSAC + ICP of the observed points onto the prior's surface (points
    back-projected from ``n_views`` views synthesized at its fit poses), accepted when the ICP
    fitness ≥ 0.8 and ≥ 90 % of the prior's points, moved into the scene, fall inside the mask
    (within ``reg.mask_pixels`` pixels) and not in front of the depth (2 cm); up to
    ``reg.restarts`` RANSAC seeds are tried until both tests pass. ``points``
    (M, 3): the prior's points in its frame
    when already rendered so (e.g. cached by :class:`online.geometry_retrieval.GeometrySearch`).

    Returns: accepted, fitness, mask_ratio, T_scene_lib (4, 4) (None when nothing to register).
    """

    reg = reg or RegistrationConfig()
    depth, inst, Kc, Tc = frame.depth, frame.instances, frame.K, frame.T_world_cam
    # The reprojection test looks points up in the whole mask: a mask pixel without depth is
    # unknown and passes (reprojection_ratio); only pixels with depth are registered.
    mask = np.asarray(inst) == iid
    obs = backproject_depth(np.where(mask & (np.asarray(depth) > 0), depth, 0.0), Kc, Tc)
    if points is None:
        n = len(prior.K)
        pick = np.linspace(0, n - 1, min(n_views, n)).round().astype(int)
        syn = prior.synthesize(np.eye(4), pick, size=64, depth="surface")
        points = np.concatenate(
            [
                backproject_depth(syn.depth[i], syn.K[i], syn.T_world_cam[i])
                for i in range(syn.n_views)
            ]
        )
    pts = np.asarray(points, np.float64)
    if len(obs) < 10 or len(pts) < 10:  # nothing to register (e.g. an empty prior)
        return {
            "accepted": False,
            "fitness": 0.0,
            "mask_ratio": 0.0,
            "T_scene_lib": None,
            "reason": f"too few points: {len(obs)} observed, {len(pts)} on the prior",
        }
    if reg.restarts < 1:
        raise ValueError(f"restarts must be >= 1, got {reg.restarts}")
    best = None
    for k in range(reg.restarts):
        res = register(obs, pts, reg, seed=reg.seed + k)  # observed (scene) → prior (library)
        T = np.linalg.inv(res.T_target_source)  # library frame → scene
        moved = pts @ T[:3, :3].T + T[:3, 3]
        ratio = reprojection_ratio(moved, depth, mask, Kc, Tc, reg.depth_tolerance, reg.mask_pixels)
        ok = bool(res.accepted and ratio >= reg.mask_ratio_min)
        out = {
            "accepted": ok,
            "fitness": res.fitness,
            "mask_ratio": ratio,
            "T_scene_lib": T,
            "runs": k + 1,
        }
        if best is None or (ok, res.fitness) > (best["accepted"], best["fitness"]):
            best = out
        if ok:
            break
    return best
