"""The pose search over an object's views (online/posesearch.py), on hand-made scenes:

* the red/green/blue cube of test_symmetry (a 0.4 m cube, +x red, +y green, +z blue, seen from
  the side of those faces), registered from a start turned 90° about the up axis: its quarter
  turns put the surface in the same place, colour picks the one that undoes the turn;
* the same cube all grey: every quarter turn is as good and none is a rival (the surface is in
  the same place), so the pose is accepted;
* a grey box with a block on its hidden −x face: turned 90° about the up axis the block moves to
  the −y face, also hidden, so from one view two placements of the surface 1.6 cm apart explain
  it alike: nothing is accepted (ambiguous); a second view, from the −x side, sees the block
  and the search accepts the right pose.
"""

from __future__ import annotations

import numpy as np
import pytest

from online.camera import look_at
from online.posesearch import ObjectViews, prior_surface, search_pose, surface_distance
from online.raycast.meshes import SceneRenderer
from tests.online.test_symmetry import _colour, _frame, _surface, _turn

pytest.importorskip("open3d")
trimesh = pytest.importorskip("trimesh")


def _angle(T: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))


def test_colour_breaks_the_tie():
    pts = _surface(0.01)
    views = ObjectViews()
    views.add(_frame(red=True), 3)
    out = search_pose(pts, _colour(pts, True), views, 0.01, [_turn(90.0)])
    assert out["accepted"] and not out["ambiguous"], out
    assert out["chosen_by_colour"]
    T = out["T_scene_lib"]
    assert _angle(T) < 2.0 and np.linalg.norm(T[:3, 3]) < 0.01  # the identity: the turn undone


def test_grey_cube_is_not_ambiguous():
    pts = _surface(0.01)
    views = ObjectViews()
    views.add(_frame(red=False), 3)
    out = search_pose(pts, _colour(pts, False), views, 0.01, [_turn(90.0)])
    assert out["accepted"] and not out["ambiguous"] and out["rivals"] == []
    # whichever quarter turn it kept, the surface is where the cube is
    assert surface_distance(prior_surface(pts, 0.01), out["T_scene_lib"], np.eye(4)) < 0.005


BOX = trimesh.creation.box(bounds=[[-0.2, -0.2, 0.0], [0.2, 0.2, 0.4]])
BLOCK = trimesh.creation.box(bounds=[[-0.4, 0.0, 0.0], [-0.2, 0.2, 0.3]])  # on the -x face


def _box_frame(eye) -> object:
    W, H, f = 160, 120, 150.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    grey = [np.full((len(m.vertices), 3), 0.5) for m in (BOX, BLOCK)]
    fr = SceneRenderer([BOX, BLOCK], grey).frame(
        K, look_at(np.asarray(eye, float), np.array([0.0, 0.0, 0.2])), W, H
    )
    fr.instances[fr.instances > 0] = 3  # one object
    return fr


def _box_points() -> np.ndarray:
    pts = []
    for m, other in ((BOX, BLOCK), (BLOCK, BOX)):
        p, _ = trimesh.sample.sample_surface_even(m, 6000, seed=0)
        pts.append(p[~other.contains(p)] if len(p) else p)
    return np.concatenate(pts)


def _flip_x() -> np.ndarray:
    """180° about the x axis through the box's centre (0, 0, 0.2)."""
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[2, 3] = 0.4
    return T


def test_ambiguous_until_a_view_tells():
    pts = _box_points()
    grey = np.full((len(pts), 3), 0.5)
    views = ObjectViews()
    views.add(_box_frame([1.5, 0.0, 0.2]), 3)  # sees the +x face only: the block is hidden
    # both placements as seeds: the block as it is, or flipped about x to the face's other half
    one = search_pose(pts, grey, views, 0.01, [np.eye(4), _flip_x()])
    assert one["ambiguous"] and not one["accepted"], one
    assert all(r["surface_cm"] > 1.0 for r in one["rivals"])
    views.add(_box_frame([-1.5, 0.8, 0.6]), 3)  # sees -x: the block
    two = search_pose(pts, grey, views, 0.01, [np.eye(4), _flip_x()])
    assert two["accepted"] and not two["ambiguous"], two
    assert surface_distance(prior_surface(pts, 0.01), two["T_scene_lib"], np.eye(4)) < 0.005


def test_refine_pose_corrects_a_small_offset_and_refuses_a_jump():
    """The red cube accepted 1.5 cm off along x and 2° turned: ICP on its view brings it back
    (moved ≈ 1.5 cm, within 2 mm of the truth); 6 cm off is a jump, not a refinement."""
    from online.posesearch import refine_pose

    pts = _surface(0.01)
    views = ObjectViews()
    views.add(_frame(red=True), 3)
    off = _turn(2.0)
    off[0, 3] += 0.015
    out = refine_pose(pts, views, off)
    assert out is not None and abs(out["moved_cm"] - 1.5) < 0.3, out
    T = out["T_scene_lib"]
    assert np.linalg.norm(T[:3, 3]) < 0.002 and _angle(T) < 0.5
    assert out["cost_after"] <= out["cost_before"]
    far = np.eye(4)
    far[0, 3] = 0.06
    assert refine_pose(pts, views, far) is None


def test_a_prior_of_other_colours_is_refused():
    """The cube's shape with every face green, against the red/green/blue cube seen: every
    placement explains the points, none the colours (error ≈ 0.46 > 0.2): refused, said why."""
    pts = _surface(0.01)
    views = ObjectViews()
    views.add(_frame(red=True), 3)
    green = np.tile([0.0, 1.0, 0.0], (len(pts), 1))
    out = search_pose(pts, green, views, 0.01, [np.eye(4)])
    assert out["explained"] >= 0.9 and not out["accepted"], out
    assert "colour error" in out["reason"]
