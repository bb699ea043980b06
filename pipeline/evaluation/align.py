"""``priorlib evaluate MAP --align-to FILE``: a map whose world is not the scene's (made with
``--odometry``, whose world is the first camera, or with a SLAM system's trajectory) is moved
into the scene before it is scored.

The poses the map used (``MAP/trajectory.txt``, TUM format) are paired with the scene's true
camera poses (``FILE``: a TUM trajectory, interpolated at the map's stamps; or vMAP's
``traj_w_c.txt`` form, one pose per frame, frame k's stamp being k, as ``--poses`` reads it), and
the rigid motion that best lays the map's cameras onto the true ones is applied to the map's
meshes and to the culling frames' poses. Each camera counts with two points: its centre and the
point it looks at, ``d`` ahead on its optical axis (``d``: the median distance from the
cameras to the map's objects). Positions alone (TUM's ``evaluate_ate.py``) leave the rotation to
a short walk's few, noisy centres: on a 12-frame arc with 0.6 cm ATE they turned the map 7°
off, which moved objects a metre away by 12 cm. Horn's method, no scale. The ATE (TUM's
definition: positions, their own best alignment) is reported with it (``metrics.json``'s
``aligned``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from online.errors import InputError
from online.sequences.odometry import align_rigid, ate
from online.sequences.recording import interpolate_poses, read_pose_file, read_tum_trajectory

__all__ = ["alignment"]


def _chordal_mean(R: np.ndarray) -> np.ndarray:
    """The rotation nearest (Frobenius) to the mean of rotations R (N, 3, 3)."""
    U, _, Vt = np.linalg.svd(R.mean(0))
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def alignment(map_dir: Path, truth: Path, focus=None) -> tuple[np.ndarray, dict]:
    """(M (4, 4) scene ← map, the record for metrics.json); ``focus`` (3,): where the map's
    objects are, in its world (None: 1 m ahead of the cameras). InputError naming the file when
    the map has no trajectory, the two share fewer than 3 frames, or a file is not one."""
    traj = Path(map_dir) / "trajectory.txt"
    if not traj.is_file():
        raise InputError(map_dir, "no trajectory.txt: --align-to needs the poses the map used")
    stamps, P = read_tum_trajectory(traj)
    gst, G = read_pose_file(truth)
    if gst is None:  # one pose per frame: frame k at stamp k
        gst = np.arange(len(G), dtype=np.float64)
    keep, Gk = interpolate_poses(gst, G, stamps)
    n = int(keep.sum())
    if n < 3:
        raise InputError(
            truth,
            f"only {n} of the map's {len(stamps)} frames ({traj}) fall within its time span "
            f"[{gst[0]:.6f}, {gst[-1]:.6f}]: cannot align (the same recording's poses?)",
        )
    Pk = P[keep]
    c, g = Pk[:, :3, 3], Gk[:, :3, 3]
    d = 1.0 if focus is None else float(np.median(np.linalg.norm(c - np.asarray(focus), axis=1)))
    d = max(d, 0.1)
    a = np.concatenate([c, c + d * Pk[:, :3, 2]])  # centres and the points they look at
    b = np.concatenate([g, g + d * Gk[:, :3, 2]])
    s = np.linalg.svd(a - a.mean(0), compute_uv=False)
    if s[1] > 1e-3 * max(s[0], 1e-9) and s[0] > 1e-6:
        M, how = align_rigid(a, b), f"camera centres and the points {d:.2f} m ahead (Horn)"
    else:  # all on one line: the rotation about it is the orientations'
        M = np.eye(4)
        M[:3, :3] = _chordal_mean(Gk[:, :3, :3] @ np.transpose(Pk[:, :3, :3], (0, 2, 1)))
        M[:3, 3] = (g - c @ M[:3, :3].T).mean(0)
        how = "camera orientations (the cameras lie on a line)"
    if not np.isfinite(M).all():
        raise InputError(traj, "the alignment is not finite")
    rms, worst = ate(Pk, Gk)
    record = {
        "to": str(truth),
        "trajectory": str(traj),
        "frames": n,
        "by": how,
        "ate_rmse_cm": round(100 * rms, 3),
        "ate_max_cm": round(100 * worst, 3),
        "T_scene_map": np.round(M, 9).tolist(),
    }
    return M, record
