"""Marching-cubes meshes from a fitted model: world frame, orientation, colours, grid sizes."""

from __future__ import annotations

import numpy as np
import pytest

from online.model.extract import extract_mesh, occupancy_grid


def test_mesh_in_world_frame_outward_and_coloured(bunny_fit, bunny):
    mesh = extract_mesh(bunny_fit.model, voxel=0.005)
    assert len(mesh.faces) > 1000
    # world frame: same place and size as the object's own mesh
    np.testing.assert_allclose(mesh.bounds, bunny.bounds, atol=0.01)
    assert mesh.volume > 0  # counter-clockwise seen from outside
    assert mesh.volume == pytest.approx(bunny.volume, rel=0.1)
    rgb = mesh.visual.vertex_colors[:, :3].astype(float) / 255
    # colours come from the appearance head: they follow the render's colour pattern
    from online.raycast import pattern_colors

    err = np.abs(rgb - pattern_colors(mesh.vertices)).mean()
    assert err < 0.1, err


def test_grid_mode_and_cavity_filling(bunny_fit):
    occ, origin, spacing = occupancy_grid(bunny_fit.model, grid=64)
    assert occ.shape == (64, 64, 64)
    np.testing.assert_allclose(origin + spacing * 63, bunny_fit.model.box_max, rtol=1e-6)
    filled = extract_mesh(bunny_fit.model, grid=64)
    raw = extract_mesh(bunny_fit.model, grid=64, fill_cavities=False, color=False)
    assert len(filled.split(only_watertight=False)) <= len(raw.split(only_watertight=False))
    assert filled.volume >= raw.volume - 1e-9


def test_bad_arguments(bunny_fit):
    with pytest.raises(ValueError, match="exactly one"):
        occupancy_grid(bunny_fit.model, voxel=0.01, grid=8)
    with pytest.raises(ValueError, match="too large"):
        occupancy_grid(bunny_fit.model, voxel=1e-5)
