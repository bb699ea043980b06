"""The generated scenes: the bundled demo scene is reproducible, and open-topped objects have
walls a one-sided renderer sees from inside (as a camera sees the inside of a bin)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from online.camera import intrinsics_from_fov, look_at
from online.raycast import SceneRenderer
from pipeline.scenes.synthetic import WALL, SceneSpec, make_bin, make_vase, write_scene
from tests.conftest import ROOT


def test_the_bundled_demo_scene_is_what_make_scene_writes(tmp_path):
    """``priorlib make-scene -o assets/demo_scene --num-objects 4 --quads 16 --seed 0``."""
    write_scene(tmp_path / "demo", SceneSpec(n_objects=4, resolution=16, seed=0))
    for name in ("mesh_semantic.ply", "info_semantic.json"):
        made = (tmp_path / "demo" / "habitat" / name).read_bytes()
        assert made == (ROOT / "assets" / "demo_scene" / "habitat" / name).read_bytes(), name


def _mesh(v, q):
    return trimesh.Trimesh(v, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]), process=False)


@pytest.mark.parametrize("make", [make_bin, make_vase])
def test_open_tops_have_a_rim_of_the_wall_thickness(make):
    h = 0.35
    v, _ = make(12, h)
    r_top = np.linalg.norm(v[np.isclose(v[:, 2], h)][:, :2], axis=1)
    assert np.isclose(r_top.max() - r_top.min(), WALL)  # outer and inner rim
    v0, _ = make(12, h, wall=0.0)
    assert len(v0) * 2 == len(v)  # one surface: the outer one only


def test_a_bin_is_seen_from_inside():
    """A camera above the front rim looking through the open top at the inner back wall
    (h = 0.35: radius 10.5 cm): the centre pixel hits the bin's inner surface at the target's
    depth; with ``wall`` = 0 (one surface, normals out) the one-sided ray passes that wall's
    back face and sees nothing there — the hole the demo's bin had in its masks."""
    h = 0.35
    make = make_bin
    v, q = make(12, h)
    r_top = np.linalg.norm(v[np.isclose(v[:, 2], h)][:, :2], axis=1)
    target = np.array([0.0, r_top.min() - 1e-3, 0.6 * h])  # just inside the back wall
    eye = np.array([0.0, -0.05, 1.5])
    T = look_at(eye, target, up=(0.0, 1.0, 0.0))
    K = intrinsics_from_fov(33, 33, 20.0)
    walled = SceneRenderer([_mesh(v, q)]).frame(K, T, 33, 33)
    thin = SceneRenderer([_mesh(*make(12, h, wall=0.0))]).frame(K, T, 33, 33)
    z = (np.linalg.inv(T) @ np.append(target, 1.0))[2]
    assert walled.instances[16, 16] == 1 and abs(walled.depth[16, 16] - z) < 0.01
    assert thin.instances[16, 16] == 0
