"""Camera poses from the frames themselves (``priorlib-map --odometry``), for a recording
without a trajectory: frame to frame, chained from the first frame, whose camera is the world:

    T_world_cam_0 = I,    T_world_cam_i = T_world_cam_{i-1} · T_{i-1 ← i}

where ``T_{i-1 ← i}`` maps frame i's camera points into frame i−1's. Each motion is chosen
among candidates:

- the prediction: the last motion again (constant velocity);
- Open3D's ICP variants (``candidates``), each coarse to fine at 4, 2 and 1 cm from the
  prediction, frame i's coloured point cloud to frame i−1's: coloured ICP (Park et al. 2017,
  ``registration_colored_icp``), point-to-plane ICP and generalized ICP (Segal et al. 2009);

and the one kept is the one whose pose best explains the last ``judge_frames`` frames: frame
i's pixels with depth, placed by the candidate pose and projected into each of those frames
(at their poses), cost

    c = mean over pixels of  ½ min(|D_j(π(x)) − z_j(x)| / (``depth_tolerance`` · z_j), 1)
                           + ½ min(|C_j(π(x)) − C_i(p)|₁ / 3 / ``color_tolerance``, 1)

(1 for a pixel that falls outside frame j or on a pixel without depth). Why not one ICP
alone: on a room seen from afar (mostly floor) each ICP objective has minima a few centimetres
away from the true motion along the floor — started at the true motion, coloured ICP settles
up to 15 cm off — and which one is wrong changes from frame to frame; the reprojection cost over
several frames tells them apart. A frame that cannot be registered (every ICP fails, or the
kept pose has an ICP fitness under ``min_fitness`` at the finest level) ends the run with an
InputError naming it: a gap would break every later pose.

Measured (``benchmarks/odometry.py``, docs/recordings.md), ATE after rigid alignment: on the
demo scene's 60-frame circle at 320 px 1.79 cm (coloured ICP alone: 4.19), on two generated
scenes' 1.42 and 1.11 cm (coloured ICP alone: 440 cm — lost — and 5.56), on the demo's 24
frames at 480 px 0.15 cm (2.16). Tried before and worse: Open3D's RGB-D odometry (legacy,
hybrid term), its tensor odometry, its tensor SLAM model (about a minute a frame on two CPU
cores), a pose graph over each frame's three predecessors, registration to the fused cloud of
all earlier frames. The map is in the first camera's frame: ``priorlib evaluate --align-to``
moves it onto true poses.
"""

from __future__ import annotations

import numpy as np

from online.errors import InputError
from online.o3dlog import logged

__all__ = [
    "OdometryConfig",
    "align_rigid",
    "ate",
    "odometry_poses",
    "reprojection_cost",
    "with_odometry",
]

ICP_KINDS = ("coloured", "point_to_plane", "generalized")
"""The ICP variants a candidate may come from (``OdometryConfig.candidates``)."""


class OdometryConfig:
    """Odometry settings."""

    max_depth: float = 6.0
    """Depths beyond this (metres) are not used."""
    voxels: tuple[float, ...] = (0.04, 0.02, 0.01)
    """Voxel sizes of the coarse-to-fine levels (metres); ICP pairs points within 2.5 voxels."""
    iterations: tuple[int, ...] = (30, 20, 15)
    """ICP iterations per level."""
    min_fitness: float = 0.3
    """Least fraction of a frame's points that must find a partner at the finest level."""
    candidates: tuple[str, ...] = ICP_KINDS
    """The ICP variants run for each frame (of :data:`ICP_KINDS`), beside the prediction."""
    predict: bool = True
    """Whether the prediction (the last motion again) is a candidate itself."""
    judge_frames: int = 5
    """How many of the frames before are the candidates' poses judged on (module docstring)."""
    depth_tolerance: float = 0.03
    """Depth difference, as a share of the depth, at which a pixel's depth cost is full."""
    color_tolerance: float = 0.1
    """Mean colour difference (colours in [0, 1]) at which a pixel's colour cost is full."""


def _cloud(o3d, color, depth, K, cfg: OdometryConfig):
    from online.camera import backproject_depth

    d = np.asarray(depth, np.float64)
    m = (d > 0) & (d <= cfg.max_depth)
    pts = backproject_depth(np.where(m, d, 0.0), K, np.eye(4))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(np.asarray(color, np.float64)[m])
    return pc


def _levels(o3d, pc, cfg: OdometryConfig):
    out = []
    for v in cfg.voxels:
        q = pc.voxel_down_sample(v)
        q.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * v, max_nn=30))
        out.append(q)
    return out


def _icp(reg, kind: str, src, tgt, T: np.ndarray, cfg: OdometryConfig) -> np.ndarray:
    """Coarse to fine ICP of variant ``kind`` from ``T``; RuntimeError when it finds no pairs."""
    for s, t, v, n in zip(src, tgt, cfg.voxels, cfg.iterations):
        crit = reg.ICPConvergenceCriteria(max_iteration=n)
        if kind == "coloured":
            est = reg.TransformationEstimationForColoredICP()
            r = reg.registration_colored_icp(s, t, 2.5 * v, T, est, crit)
        elif kind == "point_to_plane":
            est = reg.TransformationEstimationPointToPlane()
            r = reg.registration_icp(s, t, 2.5 * v, T, est, crit)
        else:
            est = reg.TransformationEstimationForGeneralizedICP()
            r = reg.registration_generalized_icp(s, t, 2.5 * v, T, est, crit)
        T = np.asarray(r.transformation)
    return T


def reprojection_cost(
    color: np.ndarray,
    depth: np.ndarray,
    T_other_cam: np.ndarray,
    other_color: np.ndarray,
    other_depth: np.ndarray,
    K: np.ndarray,
    cfg: OdometryConfig,
) -> float:
    """The module docstring's cost c of a frame (colour (H, W, 3) in [0, 1], z-depth (H, W))
    placed by ``T_other_cam`` (4, 4: its camera → the other frame's camera) in the other frame
    (its colour and depth; the same K (3, 3)): 0 when every pixel lands on its own depth and
    colour, 1 when none lands on a pixel with depth."""
    return _cost(_pixels(color, depth, K, cfg), T_other_cam, other_color, other_depth, K, cfg)


def _pixels(color, depth, K, cfg: OdometryConfig):
    """(points (M, 3) in the camera, their colours (M, 3)) of a frame's pixels with depth."""
    from online.camera import backproject_depth

    d = np.asarray(depth, np.float64)
    m = (d > 0) & (d <= cfg.max_depth)
    pts = backproject_depth(np.where(m, d, 0.0), K, np.eye(4))
    return pts, np.asarray(color, np.float64)[m]


def _cost(pixels, T, other_color, other_depth, K, cfg: OdometryConfig) -> float:
    """:func:`reprojection_cost` of a frame's :func:`_pixels` placed by T."""
    pts, col = pixels
    if not len(pts):
        return 1.0
    uvw = (pts @ T[:3, :3].T + T[:3, 3]) @ np.asarray(K, np.float64).T
    z = uvw[:, 2]
    H, W = other_depth.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(uvw[:, 0] / z)
        v = np.round(uvw[:, 1] / z)
    ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    ui, vi = np.where(ok, u, 0).astype(np.int64), np.where(ok, v, 0).astype(np.int64)
    d_o = np.asarray(other_depth, np.float64)[vi, ui]
    ok &= d_o > 0
    rd = np.minimum(np.abs(d_o - z) / (cfg.depth_tolerance * np.where(ok, z, 1.0)), 1.0)
    c_o = np.asarray(other_color, np.float64)[vi, ui]
    rc = np.minimum(np.abs(c_o - col).mean(1) / cfg.color_tolerance, 1.0)
    return float(np.where(ok, 0.5 * rd + 0.5 * rc, 1.0).mean())


@logged
def odometry_poses(frames, K: np.ndarray, cfg: OdometryConfig | None = None, where=None):
    """(N, 4, 4) camera-to-world poses of ``frames`` (an iterable of (colour (H, W, 3) in
    [0, 1], depth (H, W) in metres)), the first camera the world (module docstring)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    cfg = cfg or OdometryConfig()
    K = np.asarray(K, np.float64)
    poses, prev, step, recent = [], None, np.eye(4), []
    for i, (color, depth) in enumerate(frames):
        color = np.asarray(color, np.float64)
        color = color / 255.0 if color.max() > 1.0 else color
        depth = np.asarray(depth, np.float64)
        cur = _levels(o3d, _cloud(o3d, color, depth, K, cfg), cfg)
        if prev is None:
            poses.append(np.eye(4))
        else:
            T, fit = _choose(reg, cur, prev, step, poses, recent, color, depth, K, cfg)
            if fit < cfg.min_fitness or not np.isfinite(T).all():
                raise InputError(
                    where,
                    f"--odometry lost track at frame {i}: it could not be registered to frame "
                    f"{i - 1} (fitness {fit:.2f}: too little overlap or depth); give the poses "
                    "with --poses",
                )
            step = T  # the last motion: the next frame's prediction
            poses.append(poses[-1] @ T)
        prev = cur
        recent = (recent + [(len(poses) - 1, color, depth)])[-max(1, cfg.judge_frames) :]
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def _choose(reg, cur, prev, step, poses, recent, color, depth, K, cfg: OdometryConfig):
    """(the kept motion T_{i-1 ← i}, its ICP fitness at the finest level) (module docstring)."""
    found = []
    if min(len(cur[-1].points), len(prev[-1].points)) >= 30:
        for kind in cfg.candidates:
            try:
                found.append(_icp(reg, kind, cur, prev, step, cfg))
            except RuntimeError:  # no pairs within reach: this variant has no candidate
                pass
    found = [T for T in found if np.isfinite(T).all()]
    if cfg.candidates and not found:
        return step, 0.0  # no ICP variant found pairs: the frame is not registered
    cands = ([step] if cfg.predict else []) + found
    if len(cands) > 1:
        from online.camera import invert_pose

        pixels = _pixels(color, depth, K, cfg)  # once; each candidate only moves them

        def cost(T):
            P = poses[-1] @ T
            return sum(_cost(pixels, invert_pose(poses[k]) @ P, c, d, K, cfg) for k, c, d in recent)

        best = min(cands, key=cost)
    else:
        best = cands[0]
    fit = reg.evaluate_registration(cur[-1], prev[-1], 2.5 * cfg.voxels[-1], best).fitness
    return best, fit


def with_odometry(seq, cfg: OdometryConfig | None = None):
    """``seq`` with the poses of :func:`odometry_poses` over its frames (read once, in order;
    a :class:`~online.sequences.recording.Reposed` naming odometry as its pose source)."""
    from online.sequences.recording import Reposed

    def frames():
        for i in range(len(seq)):
            f = seq[i]
            yield f.color, f.depth

    poses = odometry_poses(frames(), np.asarray(seq.K, np.float64), cfg, getattr(seq, "root", None))
    return Reposed(
        seq,
        range(len(seq)),
        poses,
        {
            "source": "odometry",
            "method": "Open3D ICP (coloured, point-to-plane, generalized) frame to frame, the pose that best reprojects into the last frames kept",
        },
    )


def align_rigid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The 4×4 rigid motion M minimising Σ ‖M·a_i − b_i‖² over points a, b (N, 3) (Horn /
    Umeyama without scale, as TUM's evaluate_ate.py aligns a trajectory to the ground truth)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ma, mb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((b - mb).T @ (a - ma))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    M = np.eye(4)
    M[:3, :3] = U @ D @ Vt
    M[:3, 3] = mb - M[:3, :3] @ ma
    return M


def ate(P: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    """(RMS, max) position error in metres of poses P (N, 4, 4) against G after the best rigid
    alignment of P's positions onto G's (:func:`align_rigid`: TUM's evaluate_ate.py)."""
    a, b = P[:, :3, 3], G[:, :3, 3]
    M = align_rigid(a, b)
    e = np.linalg.norm(a @ M[:3, :3].T + M[:3, 3] - b, axis=1)
    return float(np.sqrt((e**2).mean())), float(e.max())
