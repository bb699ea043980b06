"""The paper's evaluation protocols, worked by hand: vMAP's 256-point cap and oriented-box
crop (Table 2), RO-MAP's 64³ grid over the object's box + 10 % (Table 1), full-mesh scores, the
1 cm scene-level TSDF (Table 3)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from online.model.extract import grid_layout, occupancy_grid
from online.sequences.frame import Frame
from pipeline.evaluation.metrics import (
    clip_to_halfspace,
    crop_to_box,
    crop_to_oriented_box,
    surface_metrics,
)


def test_the_256_cap_by_hand():
    """Box 2.0 × 0.5 × 1.5 m at 5 mm: 2.0 / 0.005 + 1 = 401, 0.5 / 0.005 + 1 = 101,
    1.5 / 0.005 + 1 = 301 points. Capped at 256: x and z get 256 points, spacing
    2.0 / 255 = 7.843 mm and 1.5 / 255 = 5.882 mm; y keeps 101 at 5 mm."""
    lo, hi = np.zeros(3), np.array([2.0, 0.5, 1.5])
    n, sp = grid_layout(lo, hi, voxel=0.005)
    assert n.tolist() == [401, 101, 301] and np.allclose(sp, 0.005)
    n, sp = grid_layout(lo, hi, voxel=0.005, max_side=256)
    assert n.tolist() == [256, 101, 256]
    np.testing.assert_allclose(sp, [2.0 / 255, 0.005, 1.5 / 255])
    np.testing.assert_allclose(lo + sp * (n - 1), [2.0, 0.5, 1.5])  # the box, end to end
    # a small object is untouched by the cap: 10 cm → 21 points at 5 mm
    n, _ = grid_layout(lo, np.full(3, 0.1), voxel=0.005, max_side=256)
    assert n.tolist() == [21, 21, 21]
    with pytest.raises(ValueError, match="max_side"):
        grid_layout(lo, hi, voxel=0.005, max_side=1)


def test_occupancy_grid_follows_the_cap_and_a_given_box():
    from online.model.config import ModelConfig
    from online.model.field import ObjectModel

    torch.manual_seed(0)
    model = ObjectModel(ModelConfig(), np.zeros(3), np.array([2.0, 0.2, 0.3]))
    occ, origin, spacing = occupancy_grid(model, voxel=0.005, max_side=64)
    assert occ.shape == (64, 41, 61)
    np.testing.assert_allclose(spacing, [2.0 / 63, 0.005, 0.005], rtol=1e-6)
    occ, origin, spacing = occupancy_grid(model, grid=8, box=([0.5, 0, 0], [1.0, 0.1, 0.1]))
    assert occ.shape == (8, 8, 8)
    np.testing.assert_allclose(origin, [0.5, 0, 0])
    np.testing.assert_allclose(spacing, [0.5 / 7, 0.1 / 7, 0.1 / 7])


def _box_mesh(extents, angle_deg, center):
    T = trimesh.transformations.rotation_matrix(np.radians(angle_deg), [0, 0, 1])
    T[:3, 3] = center
    return trimesh.creation.box(extents=extents, transform=T), T


def _plane(size, T, z=0.0, n=1):
    """A square of side ``size`` in the box frame's plane z, triangulated n × n, moved by T."""
    g = np.linspace(-size / 2, size / 2, n + 1)
    x, y = np.meshgrid(g, g, indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)
    i = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return trimesh.Trimesh(trimesh.transform_points(v, T), f, process=False)


def test_the_oriented_box_crop_by_hand():
    """GT: a 1.0 × 0.5 × 0.2 m box turned 30° about z at (2, 1, 0.5). Its oriented box with
    extents / 0.9 spans ±0.5556 × ±0.2778 × ±0.1111 m in its own frame. The reconstruction: a
    3 m square through the box's centre, in the box's xy plane (2 triangles, every vertex far
    outside). Cut along the planes it keeps the rectangle 1.1111 × 0.5556 m: area
    (1 / 0.9) · (0.5 / 0.9) = 0.61728 m², every vertex inside the enlarged box. The old
    axis-aligned crop keeping whole faces keeps nothing of it."""
    gt, T = _box_mesh([1.0, 0.5, 0.2], 30.0, [2.0, 1.0, 0.5])
    rec = _plane(3.0, T)
    out = crop_to_oriented_box(rec, gt)
    assert out.area == pytest.approx(0.5 / 0.81, rel=1e-9)
    local = trimesh.transform_points(out.vertices, np.linalg.inv(T))
    h = np.array([0.5, 0.25, 0.1]) / 0.9
    assert (np.abs(local) <= h + 1e-9).all()
    np.testing.assert_allclose(np.abs(local[:, :2]).max(0), h[:2], atol=1e-9)
    assert len(crop_to_box(rec, gt.bounds[0], gt.bounds[1]).faces) == 0
    # a plane 0.2 m above the box's centre (outside ±0.1111) is cut away entirely
    assert len(crop_to_oriented_box(_plane(3.0, T, z=0.2), gt).faces) == 0
    # a corner of the axis-aligned box that is outside the turned box: kept by the old crop,
    # cut by vMAP's. The AABB corner (max x, max y) lies outside the oriented box.
    corner = gt.bounds[1] - 0.01
    tiny = trimesh.creation.icosphere(1, radius=0.005)
    tiny.apply_translation([corner[0], corner[1], 0.5])
    assert len(crop_to_box(tiny, gt.bounds[0], gt.bounds[1]).faces) == len(tiny.faces)
    assert len(crop_to_oriented_box(tiny, gt).faces) == 0


def test_clip_to_halfspace_cuts_faces_at_the_plane_and_keeps_winding():
    """By hand: triangle (0,0,0), (2,0,0), (0,2,0) (normal +z) cut by x ≤ 1 (origin (1,0,0),
    normal (−1,0,0)): the part x ≤ 1 is the quad (0,0), (1,0), (1,1), (0,2) of area 1.5, in two
    triangles with normal +z; colours interpolate (0 at x = 0, 200 at x = 2 → 100 on the cut)."""
    V = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0]], float)
    F = np.array([[0, 1, 2]])
    A = np.array([[0.0], [200.0], [0.0]])
    v, f, a = clip_to_halfspace(V, F, A, np.array([1.0, 0, 0]), np.array([-1.0, 0, 0]))
    m = trimesh.Trimesh(v, f, process=False)
    assert len(f) == 2 and m.area == pytest.approx(1.5)
    assert (m.face_normals[:, 2] > 0.99).all()
    on_cut = np.isclose(v[:, 0], 1.0)
    np.testing.assert_allclose(a[on_cut, 0], 100.0)
    # the other side, x ≥ 1: one triangle (1,0), (2,0), (1,1) of area 0.5
    v, f, _ = clip_to_halfspace(V, F, None, np.array([1.0, 0, 0]), np.array([1.0, 0, 0]))
    m = trimesh.Trimesh(v, f, process=False)
    assert len(f) == 1 and m.area == pytest.approx(0.5) and m.face_normals[0, 2] > 0.99


def test_full_mesh_scores_have_no_sampling_floor():
    """A mesh against itself scores 0 cm and 100 % (10k samples do not: their points are
    mm apart); the same mesh 2 cm up: every vertex is exactly 2 cm from the other plane."""
    from pipeline.evaluation.metrics import mesh_metrics

    T = np.eye(4)
    g = _plane(1.0, T, n=20)
    full = surface_metrics(g, g)
    assert full["accuracy_cm"] == pytest.approx(0, abs=1e-5) and full["cr_1cm"] == 100.0
    assert mesh_metrics(g, g)["accuracy_cm"] > 0.1  # the floor of 10k samples on 1 m²
    up = g.copy()
    up.apply_translation([0, 0, 0.02])
    m = surface_metrics(up, g)
    assert m["accuracy_cm"] == pytest.approx(2.0, abs=1e-4)
    assert m["completion_cm"] == pytest.approx(2.0, abs=1e-4)
    assert m["cr_1cm"] == 0.0 and m["cr_5cm"] == 100.0


def test_the_1cm_scene_tsdf_by_hand():
    """One frame of a plane at z = 1 m from a camera at the origin (64 × 48 px, f = 64, c =
    (31.5, 23.5)): |x| ≤ 31.5 / 64 = 0.492 m, |y| ≤ 23.5 / 64 = 0.367 m. The left half is
    background (id 0), the right half object 5. The scene volume fuses both halves into one
    surface at z = 1 whose vertices lie on the 1 cm lattice (x, y on multiples of 1 cm where
    marching cubes crosses a voxel edge along z); the object-level TSDF leaves the
    background out."""
    from online.mapping.tsdf import SCENE, ObjectTSDF, SceneTSDF, TSDFConfig

    H, W = 48, 64
    K = np.array([[64.0, 0.0, 31.5], [0.0, 64.0, 23.5], [0.0, 0.0, 1.0]])
    color = np.broadcast_to(np.float32([0.2, 0.4, 0.6]), (H, W, 3))
    depth = np.ones((H, W), np.float32)
    inst = np.zeros((H, W), np.int64)
    inst[:, W // 2 :] = 5
    scene = SceneTSDF(TSDFConfig(voxel=0.01))
    assert scene.add_frame(Frame(color, depth, inst, K, np.eye(4)))["observed"] == [SCENE]
    m = scene.mesh(SCENE)
    v = np.asarray(m.vertices)
    np.testing.assert_allclose(v[:, 2], 1.0, atol=1e-4)
    # the whole view's footprint, both halves, within a voxel of its edges
    assert v[:, 0].min() < -0.48 and v[:, 0].max() > 0.48
    assert v[:, 1].min() < -0.35 and v[:, 1].max() > 0.35
    assert np.abs(v[:, 0]).max() <= 0.492 + 0.01 and np.abs(v[:, 1]).max() <= 0.367 + 0.01
    # vertices at z = 1 come from edges along z: their x and y sit on the 1 cm lattice
    xs = np.unique(np.round(v[:, 0], 6))
    np.testing.assert_allclose(np.diff(xs), 0.01, atol=1e-6)
    np.testing.assert_allclose(xs / 0.01, np.round(xs / 0.01), atol=1e-4)
    assert len(xs) == pytest.approx(98, abs=2)  # 0.984 m / 1 cm
    # the object-level TSDF fuses only id 5 (x > 0), at its own 5 mm
    obj = ObjectTSDF(TSDFConfig(voxel=0.005))
    assert obj.add_frame(Frame(color, depth, inst, K, np.eye(4)))["observed"] == [5]
    vo = np.asarray(obj.mesh(5).vertices)
    assert vo[:, 0].min() > -0.01
    np.testing.assert_allclose(np.diff(np.unique(np.round(vo[:, 0], 6))), 0.005, atol=1e-6)
    # no depth: nothing fused, said
    assert scene.add_frame(Frame(color, np.zeros((H, W)), inst, K, np.eye(4)))["observed"] == []


def test_the_paper_map_profile_holds_the_papers_values():
    """workflows/paper-map.yaml, read as priorlib-map --config reads it, against the
    supplementary's numbers (§3.1, §3.4)."""
    from pathlib import Path

    from online.mapping.config import load_config

    c = load_config(Path(__file__).parents[3] / "workflows" / "paper-map.yaml")
    k = c.keyframes
    assert (k.every, k.max, c.steps_per_frame, k.per_step) == (25, 20, 3, 6)
    assert (c.min_pixels, c.background.keyframe_every, c.model.box_margin) == (100, 50, 0.1)
    assert c.fill_cavities is False  # no mesh post-processing
    assert c.unseen_inside is True  # priorlib's: space no view saw empty (docs/reproduce.md)
    assert (
        c.pause.enabled is False and c.lr_decay.constant
    )  # every object every frame, constant rates
    f = c.fit
    assert (f.rays, f.n_surface, f.n_near) == (9600, 13, 1)
    assert 3 * f.sigma == pytest.approx(0.05)
    assert (f.lr_grid, f.lr_mlp, f.weight_decay) == (5e-3, 3.5e-4, 0.1)
