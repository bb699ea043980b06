"""The seeded shell sampler: determinism, aim, distance, object in view, coverage, up."""

from __future__ import annotations

import numpy as np
import pytest

from online.camera import project
from pipeline.render.cameras import cameras_for, fit_distance, sample_cameras
from tests.pipeline.render.conftest import small_cfg


def test_same_seed_same_cameras_other_seed_other_cameras(airplane_open):
    cfg = small_cfg(views=40)
    K1, T1 = cameras_for(airplane_open, cfg)
    K2, T2 = cameras_for(airplane_open, cfg)
    _, T3 = cameras_for(airplane_open, small_cfg(views=40, seed=1))
    assert np.array_equal(T1, T2) and np.array_equal(K1, K2)
    assert not np.allclose(T1, T3)


def test_poses_are_rigid_and_aim_at_the_centre(airplane_open):
    cfg = small_cfg(views=40)
    K, T = cameras_for(airplane_open, cfg)
    assert K.shape == (40, 3, 3) and T.shape == (40, 4, 4)
    R = T[:, :3, :3]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    to_centre = airplane_open.center - T[:, :3, 3]
    to_centre /= np.linalg.norm(to_centre, axis=1, keepdims=True)
    assert np.allclose(np.einsum("ij,ij->i", to_centre, R[:, :, 2]), 1.0)  # z looks at centre
    # intrinsics: fx = (W/2)/tan(fov/2), centred principal point (pixel centres at integers)
    assert np.allclose(K[:, 0, 0], 40 / np.tan(np.deg2rad(25)))
    assert np.allclose(K[:, 0, 2], 39.5) and np.allclose(K[:, 1, 2], 39.5)


def test_distance_in_shell_and_whole_object_in_view(bunny_open):
    cfg = small_cfg(views=40, resolution=64)
    K, T = cameras_for(bunny_open, cfg)
    d = np.linalg.norm(T[:, :3, 3] - bunny_open.center, axis=1)
    d_fit = fit_distance(bunny_open.radius, cfg.fov_deg)
    assert (d >= cfg.radius_min * d_fit - 1e-9).all() and (d <= cfg.radius_max * d_fit + 1e-9).all()
    for k, t in zip(K, T):
        uv, z = project(bunny_open.vertices, k, t)
        assert (z > 0).all()
        # margin: every vertex at least ~5% of the image away from the border
        assert (uv > 0.05 * 64).all() and (uv < 0.95 * 64 - 1).all()


def test_directions_cover_the_sphere_and_up_points_up():
    K, T = sample_cameras(np.zeros(3), 1.0, 40, 32, seed=3)
    dirs = T[:, :3, 3] / np.linalg.norm(T[:, :3, 3], axis=1, keepdims=True)
    octants = {tuple(s) for s in (np.sign(dirs) > 0).astype(int)}
    assert len(octants) == 8
    # pairwise: no two cameras closer than 10 degrees (well spread, unlike i.i.d. sampling)
    cos = dirs @ dirs.T - 2 * np.eye(40)
    assert cos.max() < np.cos(np.deg2rad(10))
    # image "up" (−y of the OpenCV camera) has a positive world-z component off the poles
    side = np.abs(dirs[:, 2]) < 0.9
    assert (-T[side, 2, 1] > 0).all()


def test_elevation_band_and_custom_up():
    _, T = sample_cameras(np.zeros(3), 1.0, 30, 32, elevation_deg=(10, 60), up=(0, 1, 0))
    el = np.rad2deg(np.arcsin(T[:, 1, 3] / np.linalg.norm(T[:, :3, 3], axis=1)))
    assert (el >= 10 - 1e-6).all() and (el <= 60 + 1e-6).all()


def test_bad_arguments():
    with pytest.raises(ValueError, match="radius"):
        fit_distance(0.0, 50)
    with pytest.raises(ValueError, match="center"):
        sample_cameras(np.zeros(2), 1.0, 4, 32)
    with pytest.raises(ValueError, match="radius_min"):
        small_cfg(radius_min=0.5)
