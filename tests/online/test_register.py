"""Registration on a real mesh (pymeshlab's bunny) with Open3D: recovers a known rigid motion."""

import numpy as np
import pytest
import trimesh

from online.camera import intrinsics_from_fov, look_at
from online.register import RegistrationConfig, register, reprojection_ratio


def _rot(axis, deg):
    return trimesh.transformations.rotation_matrix(np.deg2rad(deg), axis)


@pytest.fixture
def bunny(sample_meshes):
    m = trimesh.load(sample_meshes / "bunny.obj", process=False)
    m.apply_scale(0.3 / m.extents.max())  # a 30 cm bunny
    return m


def test_register_recovers_known_pose(bunny):
    """Two different surface samplings, one moved by a known motion: RANSAC + ICP find it."""
    src = trimesh.sample.sample_surface(bunny, 20000, seed=0)[0]
    T = _rot([0.3, 1, 0.2], 35)
    T[:3, 3] = [0.4, -0.2, 0.1]
    tgt = trimesh.sample.sample_surface(bunny, 20000, seed=1)[0] @ T[:3, :3].T + T[:3, 3]
    res = register(src, tgt, RegistrationConfig(voxel=0.005))
    assert res.accepted and res.fitness > 0.8
    R_err = res.T_target_source[:3, :3] @ T[:3, :3].T
    angle = np.degrees(np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1)))
    assert angle < 2.0
    assert np.linalg.norm(res.T_target_source[:3, 3] - T[:3, 3]) < 0.01


def test_reprojection_ratio_true_pose_passes_wrong_pose_fails(bunny):
    from online.raycast import pattern_colors, render_mesh

    W = H = 128
    K = intrinsics_from_fov(W, H, 60)
    Twc = look_at([0.0, -0.8, 0.3], bunny.bounds.mean(0))
    views = render_mesh(bunny.vertices, bunny.faces, pattern_colors(bunny.vertices), K, Twc[None])
    depth, mask = views.depth[0], views.mask[0]
    pts = trimesh.sample.sample_surface(bunny, 5000, seed=2)[0]
    assert reprojection_ratio(pts, depth, mask, K, Twc) >= 0.9  # the paper's acceptance
    shifted = pts + [0.0, -0.15, 0.0]  # 15 cm towards the camera: in front of the measured surface
    assert reprojection_ratio(shifted, depth, mask, K, Twc) < 0.5
    with pytest.raises(ValueError, match="same"):
        reprojection_ratio(pts, depth, mask[:10], K, Twc)


def test_unrelated_shapes_are_rejected(bunny):
    src = trimesh.sample.sample_surface(bunny, 10000, seed=0)[0]
    box = trimesh.creation.box((0.3, 0.05, 0.3))
    tgt = trimesh.sample.sample_surface(box, 10000, seed=0)[0]
    assert not register(src, tgt, RegistrationConfig(voxel=0.005)).accepted


def test_reprojection_ratio_checks_points_before_counting():
    import numpy as np
    import pytest

    from online.register import reprojection_ratio

    with pytest.raises(ValueError, match=r"points_world must be \(N, 3\), got \(0, 2\)"):
        reprojection_ratio(
            np.zeros((0, 2)), np.ones((4, 4)), np.ones((4, 4), bool), np.eye(3), np.eye(4)
        )


def test_reprojection_ratio_pixel_tolerance_by_hand():
    """f = 1, c = (2, 2), camera at the origin looking along +z; a 5 × 5 mask of two pixels:
    (u, v) = (2, 2) at depth 1 m and (0, 2) at 2 m. Seven points and their nearest pixels:
    (0, 0, 1) → (2, 2) on the mask; (1, 0, 1) → (3, 2), one pixel off; (2, 0, 1) → (4, 2),
    two off; (1, 1, 0.9) → (3, 3), one off but 10 cm in front of D = 1; (0.4, 0, 1) → (2, 2);
    (−6, 0, 2) → (−1, 2), outside the image but one pixel from (0, 2) at its depth; (0, 0, −1)
    behind the camera. Nearest pixel only: 2 of 7 pass; within one pixel: 4 of 7."""
    K = np.array([[1.0, 0, 2], [0, 1.0, 2], [0, 0, 1]])
    depth = np.zeros((5, 5))
    mask = np.zeros((5, 5), bool)
    depth[2, 2], depth[2, 0] = 1.0, 2.0  # [v, u]
    mask[2, 2] = mask[2, 0] = True
    pts = np.array(
        [[0, 0, 1], [1, 0, 1], [2, 0, 1], [1, 1, 0.9], [0.4, 0, 1], [-6, 0, 2], [0, 0, -1.0]]
    )
    assert reprojection_ratio(pts, depth, mask, K, np.eye(4), pixels=0) == pytest.approx(2 / 7)
    assert reprojection_ratio(pts, depth, mask, K, np.eye(4), pixels=1) == pytest.approx(4 / 7)
    assert reprojection_ratio(pts, depth, mask, K, np.eye(4)) == pytest.approx(4 / 7)  # default
    assert RegistrationConfig().mask_pixels == 1
    with pytest.raises(ValueError, match="pixels"):
        reprojection_ratio(pts, depth, mask, K, np.eye(4), pixels=-1)


def test_sparse_source_coarse_features_then_fine_refinement(bunny):
    """A sparse observation (250 points on a 30 cm bunny, ~2 cm apart, as a far view gives)
    onto a dense prior: features and RANSAC at 4 cm, ICP refined on 1 cm clouds
    (``refine_voxel``) recovers the motion to < 3°, < 1 cm."""
    src = trimesh.sample.sample_surface_even(bunny, 250, seed=0)[0]
    T = _rot([0.2, 0.3, 1], 50)
    T[:3, 3] = [0.2, 0.1, -0.3]
    tgt = trimesh.sample.sample_surface(bunny, 30000, seed=1)[0] @ T[:3, :3].T + T[:3, 3]
    res = register(src, tgt, RegistrationConfig(voxel=0.04, refine_voxel=0.01))
    assert res.accepted and res.fitness > 0.95, res.fitness
    R_err = res.T_target_source[:3, :3] @ T[:3, :3].T
    angle = np.degrees(np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1)))
    assert angle < 3.0 and np.linalg.norm(res.T_target_source[:3, 3] - T[:3, 3]) < 0.01, angle


def test_seeded_registration_repeats_exactly(sample_meshes):
    """A small noisy partial view (the hard case: with Open3D's RANSAC on 2 threads, seeded
    repeats gave 2 different results here in 2 of 3 runs of 8): 16 repeats give one, and
    Open3D's thread setting is what it was before."""
    import open3d as o3d

    m = trimesh.load(sample_meshes / "bunny.obj", force="mesh")
    m.apply_scale(0.15 / m.extents.max())
    lib = trimesh.sample.sample_surface(m, 4000, seed=1)[0]
    R = _rot([0, 0, 1], np.degrees(0.7))[:3, :3]
    obs = trimesh.sample.sample_surface(m, 3000, seed=2)[0] @ R.T + [0.05, -0.02, 0.01]
    obs = obs[obs[:, 0] > np.quantile(obs[:, 0], 0.8)]
    obs = obs + np.random.default_rng(3).normal(0, 0.003, obs.shape)
    before = o3d.utility.get_max_threads()
    out = {
        (r.fitness, r.T_target_source.round(6).tobytes())
        for r in (register(obs, lib, RegistrationConfig(), seed=0) for _ in range(16))
    }
    assert len(out) == 1
    assert o3d.utility.get_max_threads() == before


def test_depth_holes_under_the_prior_are_unknown_not_failures(bunny):
    """The bunny seen from one camera, its own surface points as the prior at the true pose:
    a 24 × 24 px hole in the depth inside its mask (a ScanNet-style dropout) leaves the
    reprojection ratio where it was — a point landing on a pixel without depth is not
    contradicted by it (the paper: "have a depth larger than the depth measurement"; there is
    none). Before, the mask lost its depth-less pixels and every point on the hole failed."""
    from online.raycast import pattern_colors, render_mesh
    from online.register import check_prior
    from online.sequences import Frame

    W = H = 128
    K = intrinsics_from_fov(W, H, 60)
    Twc = look_at([0.0, -0.8, 0.3], bunny.bounds.mean(0))
    views = render_mesh(bunny.vertices, bunny.faces, pattern_colors(bunny.vertices), K, Twc[None])
    depth, mask = views.depth[0].astype(np.float32), views.mask[0]
    inst = np.where(mask, 7, 0)
    # the prior's points: the visible surface, back-projected from the same view (true pose)
    from online.camera import backproject_depth

    pts = backproject_depth(depth, K, Twc)
    holed = depth.copy()
    vs, us = np.nonzero(mask)
    v0, u0 = int(np.median(vs)), int(np.median(us))
    holed[v0 - 12 : v0 + 12, u0 - 12 : u0 + 12] = 0.0
    on_hole = ((holed == 0) & mask).sum()
    assert on_hole > 0.1 * mask.sum()  # a real hole: over 10 % of the object's pixels
    reg = RegistrationConfig(voxel=0.01)
    full = check_prior(7, None, Frame(views.color[0], depth, inst, K, Twc), reg, points=pts)
    hole = check_prior(7, None, Frame(views.color[0], holed, inst, K, Twc), reg, points=pts)
    assert full["mask_ratio"] >= 0.9 and full["accepted"]
    assert hole["mask_ratio"] >= 0.9 and hole["accepted"], hole
    assert abs(hole["mask_ratio"] - full["mask_ratio"]) < 0.03
