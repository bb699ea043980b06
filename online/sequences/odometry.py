"""Camera poses from the frames themselves (``priorlib-map --odometry``), for a recording
without a trajectory: each frame's coloured point cloud registered to its predecessor's with
Open3D's coloured ICP (Park et al. 2017: ``registration_colored_icp``, coarse to fine at 4, 2
and 1 cm, the last motion as the first guess), chained from the first frame, whose camera is
the world:

    T_world_cam_0 = I,    T_world_cam_i = T_world_cam_{i-1} · T_{i-1 ← i}

where ``T_{i-1 ← i}`` maps frame i's camera points into frame i−1's. A frame that cannot be
registered (too few points, ICP fitness under ``min_fitness``) ends the run with an
InputError naming it: a gap would break every later pose.

Measured (``benchmarks/odometry.py``, docs/recordings.md): ATE after rigid alignment 2.16 cm on
the demo scene's 24 frames at 480 px, 4.19 cm on its 60-frame circle at 320 px (mostly floor in
view) — frame-to-frame tracking drifts, above the 2 cm a frame-to-model tracker should reach.
Tried on those 60 frames and worse: Open3D's RGB-D odometry (legacy, hybrid term: it moves
away from the true motion even when started there), its tensor odometry (point-to-plane, frame
to frame: 37 cm), its tensor SLAM model (frame to model: about a minute a frame on two CPU
cores), a pose graph over each frame's three predecessors (5.1 cm), registration to the fused
cloud of all earlier frames (slides along the floor), more ICP iterations or other voxel sizes
and normal radii. The map is in the first camera's frame: ``priorlib evaluate --align-to``
moves it onto true poses.
"""

from __future__ import annotations

import numpy as np

from online.errors import InputError
from online.o3dlog import logged

__all__ = ["OdometryConfig", "align_rigid", "ate", "odometry_poses", "with_odometry"]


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


@logged
def odometry_poses(frames, K: np.ndarray, cfg: OdometryConfig | None = None, where=None):
    """(N, 4, 4) camera-to-world poses of ``frames`` (an iterable of (colour (H, W, 3) in
    [0, 1], depth (H, W) in metres)), the first camera the world (module docstring)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    cfg = cfg or OdometryConfig()
    poses, prev, step = [], None, np.eye(4)
    for i, (color, depth) in enumerate(frames):
        cur = _levels(o3d, _cloud(o3d, color, depth, K, cfg), cfg)
        if prev is None:
            poses.append(np.eye(4))
        else:
            T, fit = step, 0.0
            if min(len(cur[-1].points), len(prev[-1].points)) >= 30:
                for src, tgt, v, n in zip(cur, prev, cfg.voxels, cfg.iterations):
                    r = reg.registration_colored_icp(
                        src,
                        tgt,
                        2.5 * v,
                        T,
                        reg.TransformationEstimationForColoredICP(),
                        reg.ICPConvergenceCriteria(max_iteration=n),
                    )
                    T, fit = np.asarray(r.transformation), r.fitness
            if fit < cfg.min_fitness or not np.isfinite(T).all():
                raise InputError(
                    where,
                    f"--odometry lost track at frame {i}: it could not be registered to frame "
                    f"{i - 1} (fitness {fit:.2f}: too little overlap or depth); give the poses "
                    "with --poses",
                )
            step = T  # the last motion: the next frame's first guess
            poses.append(poses[-1] @ T)
        prev = cur
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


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
        {"source": "odometry", "method": "Open3D coloured ICP, frame to frame"},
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
