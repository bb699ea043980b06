"""online.mapping.unseen: space no view saw empty is an object's inside when meshing
(``MapperConfig.unseen_inside``, the paper profile's; issue 26 §1)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from online.mapping.unseen import SeenEmpty, classify
from online.views import ViewSet


def _view(depth: np.ndarray, f: float = 2.0, mask=None) -> ViewSet:
    """One camera at the origin looking along +z (OpenCV frame), centre pixel (1, 1); the
    object's mask everywhere unless given."""
    H, W = depth.shape
    K = np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])
    return ViewSet(
        np.zeros((1, H, W, 3), np.uint8),
        depth[None].astype(np.float32),
        (np.ones((H, W), bool) if mask is None else mask)[None],
        K[None],
        np.eye(4)[None],
    )


def test_what_a_view_saw_by_hand():
    """A 3×3 image, depth 2 m but a hole at pixel (u, v) = (2, 1), the object's mask but on
    the bottom row. With f = 2, the point (x, y, z) lands on u = 1 + 2 x / z, v = 1 + 2 y / z:
    (0.5, 0, 1) on the hole, (0, 0.5, 1) on the bottom row."""
    depth = np.full((3, 3), 2.0)
    depth[1, 2] = 0.0
    mask = np.ones((3, 3), bool)
    mask[2] = False
    pts = np.array(
        [
            [0.0, 0.0, 1.0],  # in front of the surface: seen empty
            [0.0, 0.0, 1.996],  # 4 mm in front: within the 5 mm tolerance, behind the object
            [0.0, 0.0, 3.0],  # behind the object
            [0.5, 0.0, 1.0],  # on the hole: nothing measured there
            [0.0, 0.0, -1.0],  # behind the camera
            [5.0, 0.0, 1.0],  # u = 11: outside the image
            [0.24, 0.0, 1.0],  # u = 1.48: rounds to the centre pixel, seen empty
            [0.0, 1.5, 3.0],  # v = 2: behind the bottom row, not the object
        ]
    )
    seen, own, other = classify([_view(depth, mask=mask)], pts)
    assert seen.tolist() == [True, False, False, False, False, False, True, False]
    assert own.tolist() == [False, True, True, False, False, False, False, False]
    assert other.tolist() == [False] * 7 + [True]
    # a negative tolerance reaches behind the surface: 2.004 < 2 + 0.005
    assert classify([_view(depth)], [[0.0, 0.0, 2.004]], tolerance=-0.005)[0].tolist() == [True]


def test_the_record_votes_cell_by_cell():
    """Cells of 0.5 m over [−0.5, 0.5] × [−0.5, 0.5] × [1, 3] (2 × 2 × 4), the surface at
    z = 2: cell centres at z = 1.25, 1.75, 2.25, 2.75, half diagonal 0.433 m. A cell is seen
    empty when its centre lies before 2 − 0.005 + 0.433: the first three layers; the fourth
    (2.75) lies behind the object, so inside (1) while more views saw it so than behind
    something else, empty (0) from a tie on. Outside the record's box the model decides."""
    rec = SeenEmpty([-0.5, -0.5, 1.0], [0.5, 0.5, 3.0], cell=0.5)
    assert rec.seen.shape == (2, 2, 4)
    rec.add(_view(np.full((3, 3), 2.0), f=1.0))
    assert rec.seen[..., :3].all() and not rec.seen[..., 3].any()
    probe = np.array([[0.1, 0.1, 2.9], [0.1, 0.1, 1.1], [0.0, 0.0, 9.0]])
    assert rec(probe).tolist() == [1, -1, -1]
    # moved by 1 m along z into a new frame: what it knew goes with it
    M = np.eye(4)
    M[2, 3] = 1.0
    moved = rec.moved(M, [-0.5, -0.5, 2.0], [0.5, 0.5, 4.0], [])
    assert moved.seen[..., :3].all() and moved(probe + [0, 0, 1]).tolist() == [1, -1, -1]
    floor = _view(np.full((3, 3), 2.0), f=1.0, mask=np.zeros((3, 3), bool))
    rec.add(_view(np.full((3, 3), 2.0), f=1.0))  # two views behind the object ...
    rec.add(floor)  # ... one behind something else: still inside
    assert rec(probe).tolist() == [1, -1, -1]
    rec.add(floor)  # a tie: no longer inside
    assert rec(probe).tolist() == [0, -1, -1]


def test_unseen_space_meshes_as_inside():
    """A fresh model is empty everywhere (occupancy ≈ sigmoid(−3)); told that no view saw the
    ball of radius 0.2 m about the box centre empty, marching cubes finds that ball's surface:
    every vertex within a voxel of r = 0.2 m from the centre (and 0 empties a full model)."""
    from online.model.config import ModelConfig
    from online.model.extract import extract_mesh
    from online.model.field import ObjectModel

    torch.manual_seed(0)
    model = ObjectModel(ModelConfig(), np.full(3, -0.5), np.full(3, 0.5))
    assert len(extract_mesh(model, voxel=0.02, color=False).vertices) == 0
    mesh = extract_mesh(
        model,
        voxel=0.02,
        color=False,
        fill_cavities=False,
        close_at_box=False,
        known=lambda p: np.where(np.linalg.norm(p, axis=1) > 0.2, -1, 1).astype(np.int8),
    )
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert len(r) > 100 and np.all(np.abs(r - 0.2) <= 0.02)


def test_objects_on_a_floor_mesh_without_inner_sheets():
    """The bunny and the cow standing on a floor (id 0), 36 frames at 30° elevation, mapped
    with the paper's keyframe rule (every 25th observation: 2 keyframes) and no mesh
    post-processing. With ``unseen_inside`` the bunny's inner sheets go (measured: accuracy
    0.51 → 0.35 cm, 4 → 1 mesh pieces; cow 0.29 → 0.28 cm) at the same completion (0.29 /
    0.25 cm both ways). Asserted: bunny accuracy ≥ 20 % better, one piece each, accuracy and
    completion otherwise within 5 %.

    Where nothing but the object hid a space — its underside seen only from above, floating
    (the same scene without its floor) — the rule closes it along its shadow down to the
    mesh box: measured there, bunny accuracy 0.53 → 0.94 cm (docs/reproduce.md says so)."""
    from online.mapping.config import KeyframeConfig
    from online.mapping.mapper import MapperConfig, ObjectMapper
    from online.model.config import FitConfig
    from online.raycast import pattern_colors
    from pipeline.evaluation.metrics import mesh_metrics
    from tests.online.mapping.scenes import _meshes, _sequence, floor_under

    torch.set_num_threads(2)
    meshes = _meshes()
    z0 = min(float(m.bounds[0, 2]) for m in meshes)
    for m in meshes:  # both on the floor
        m.apply_translation([0.0, 0.0, z0 - m.bounds[0, 2]])
    floor, _ = floor_under(meshes, 0.6)
    cols = [pattern_colors(m.vertices) for m in [*meshes, floor]]
    frames = [
        replace(f, instances=np.where(f.instances == 3, 0, f.instances))
        for f in _sequence([*meshes, floor], 36, cols=cols)
    ]
    cfg = MapperConfig(
        keyframes=KeyframeConfig(every=25, count="object"),
        fit=FitConfig(rays=2048, holdout_views=0, backend="cpu", free_space="to_depth"),
        fill_cavities=False,
        close_at_box=False,
        unseen_inside=True,
    )
    mapper = ObjectMapper(cfg)
    for f in frames:
        mapper.add_frame(f)
    for iid, gt in zip((1, 2), meshes):
        q = {}
        for rule in (True, False):
            mesh = mapper.mesh(
                iid, voxel=0.004, fill_cavities=False, close_at_box=False, unseen_inside=rule
            )
            q[rule] = mesh_metrics(mesh, gt, n_points=5000)
            if rule:
                assert len(mesh.split(only_watertight=False)) == 1, iid
        gain = 0.8 if iid == 1 else 1.05
        assert q[True]["accuracy_cm"] <= gain * q[False]["accuracy_cm"], (iid, q)
        assert q[True]["completion_cm"] <= 1.05 * q[False]["completion_cm"], (iid, q)
