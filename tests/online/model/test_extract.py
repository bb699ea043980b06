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


class _HalfSpace:
    """An analytic field for hand-worked meshes: occupied where z < 0.013 over the box
    [-0.1, 0.1]³ (a slab the box cuts on five sides), grey everywhere."""

    device = "cpu"
    box_min = np.full(3, -0.1)
    box_max = np.full(3, 0.1)

    def occupancy(self, x):
        import torch

        return (x[..., 2] < 0.013).to(torch.float32)

    def color(self, x):
        import torch

        return torch.full((*x.shape[:-1], 3), 0.5)


def test_an_open_surface_is_meshed_without_a_cap():
    """The plane z = 0.013 across the whole box: without padding marching cubes gives just
    the plane, 0.2 × 0.2 m = 0.04 m², open, at z = 0.013 (between grid points 0.01 and 0.02,
    level 0.5 halfway: 0.015 — marching cubes interpolates a step linearly); with the
    default padding the slab is closed at the box: plane + bottom (0.04 m² each) + four sides
    0.2 × ~0.115 m, a watertight box of volume 0.2 · 0.2 · ~0.115 m³."""
    f = _HalfSpace()
    open_ = extract_mesh(f, voxel=0.01, fill_cavities=False, close_at_box=False)
    closed = extract_mesh(f, voxel=0.01, fill_cavities=False)
    assert not open_.is_watertight
    assert open_.area == pytest.approx(0.04, rel=1e-6)
    np.testing.assert_allclose(open_.vertices[:, 2], 0.015, atol=1e-9)
    np.testing.assert_allclose(open_.bounds[:, :2], [[-0.1, -0.1], [0.1, 0.1]], atol=1e-9)
    assert closed.is_watertight
    # the cap sits half a voxel outside the box (the padding layer's level crossing)
    h = 0.015 - (-0.1 - 0.005)
    w = 0.2 + 0.01
    assert closed.volume == pytest.approx(w * w * h, rel=0.02)
